//! Device selection: CPU by default, CUDA where one exists, with a clear error otherwise.

use crate::error::{ModelError, Result};
use tch::Device;

/// Parses `cpu`, `cuda` or `cuda:N`. Asking for CUDA on a machine without a usable GPU is an
/// error, not a silent fall-back to the CPU.
pub fn parse_device(name: &str) -> Result<Device> {
    let name = name.trim().to_ascii_lowercase();
    if name == "cpu" {
        return Ok(Device::Cpu);
    }
    let index = match name.as_str() {
        "cuda" | "gpu" => 0,
        other => match other.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(i)) => i,
            _ => {
                return Err(ModelError::Device {
                    requested: name.clone(),
                    reason: "expected cpu, cuda or cuda:N".into(),
                });
            }
        },
    };
    if !tch::Cuda::is_available() {
        return Err(ModelError::Device {
            requested: name,
            reason: "this build of libtorch sees no CUDA device on this machine".into(),
        });
    }
    let count = tch::Cuda::device_count() as usize;
    if index >= count {
        return Err(ModelError::Device {
            requested: name,
            reason: format!("only {count} CUDA device(s) are present"),
        });
    }
    Ok(Device::Cuda(index))
}

/// The name `parse_device` accepts for `device`.
pub fn device_name(device: Device) -> String {
    match device {
        Device::Cpu => "cpu".into(),
        Device::Cuda(i) => format!("cuda:{i}"),
        other => format!("{other:?}").to_lowercase(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_parses_and_garbage_is_rejected() {
        assert_eq!(parse_device("cpu").unwrap(), Device::Cpu);
        assert_eq!(parse_device(" CPU ").unwrap(), Device::Cpu);
        assert!(matches!(
            parse_device("tpu"),
            Err(ModelError::Device { .. })
        ));
        assert!(matches!(
            parse_device("cuda:x"),
            Err(ModelError::Device { .. })
        ));
    }

    #[test]
    fn cuda_is_an_error_exactly_when_absent() {
        let r = parse_device("cuda");
        assert_eq!(r.is_ok(), tch::Cuda::is_available(), "{r:?}");
    }
}
