//! A small safetensors codec for named f32 tensors, in memory.
//!
//! The format (<https://github.com/huggingface/safetensors>): 8 bytes little-endian header length,
//! a JSON header `{name: {dtype, shape, data_offsets}, "__metadata__": {str: str}}` padded with
//! spaces to a multiple of 8, then the raw little-endian data. Files written here load in the
//! Python `safetensors` package and in `tch::Tensor::read_safetensors`. Having our own codec lets
//! the same bytes go over the network (actor weight broadcasts) and into files.

use crate::error::{ModelError, Result};
use serde_json::{Map, Value, json};
use std::collections::BTreeMap;
use tch::{Device, Kind, Tensor};

/// Named f32 tensors plus string metadata, as decoded from bytes.
pub struct Decoded {
    pub tensors: BTreeMap<String, Tensor>,
    pub metadata: BTreeMap<String, String>,
}

impl Decoded {
    /// Removes and returns tensor `name`, checking its shape.
    pub fn take(&mut self, name: &str, shape: &[i64]) -> Result<Tensor> {
        let t = self
            .tensors
            .remove(name)
            .ok_or_else(|| ModelError::Weights(format!("missing tensor {name:?}")))?;
        if t.size() != shape {
            return Err(ModelError::Weights(format!(
                "tensor {name:?} has shape {:?}, expected {shape:?}",
                t.size()
            )));
        }
        Ok(t)
    }

    pub fn meta(&self, key: &str) -> Result<&str> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| ModelError::Weights(format!("missing metadata {key:?}")))
    }
}

/// Encodes `tensors` (any device, f32 after conversion) and `metadata` as safetensors bytes.
pub fn encode(
    tensors: &[(String, &Tensor)],
    metadata: &BTreeMap<String, String>,
) -> Result<Vec<u8>> {
    let mut sorted: Vec<&(String, &Tensor)> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    let mut header = Map::new();
    if !metadata.is_empty() {
        header.insert("__metadata__".into(), json!(metadata));
    }
    let mut data: Vec<u8> = Vec::new();
    for (name, tensor) in sorted {
        let t = tensor
            .detach()
            .to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .contiguous();
        let numel = t.numel();
        let mut values = vec![0f32; numel];
        t.f_copy_data(&mut values, numel)?;
        let start = data.len();
        data.reserve(numel * 4);
        for v in values {
            data.extend_from_slice(&v.to_le_bytes());
        }
        header.insert(
            name.clone(),
            json!({"dtype": "F32", "shape": t.size(), "data_offsets": [start, data.len()]}),
        );
    }
    let mut head = serde_json::to_vec(&Value::Object(header))
        .map_err(|e| ModelError::Weights(format!("encoding header: {e}")))?;
    while head.len() % 8 != 0 {
        head.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + head.len() + data.len());
    out.extend_from_slice(&(head.len() as u64).to_le_bytes());
    out.extend_from_slice(&head);
    out.extend_from_slice(&data);
    Ok(out)
}

/// Decodes safetensors bytes holding only F32 tensors into CPU tensors on `device`.
pub fn decode(bytes: &[u8], device: Device) -> Result<Decoded> {
    let bad = |m: String| ModelError::Weights(m);
    if bytes.len() < 8 {
        return Err(bad(format!(
            "{} bytes is too short for a safetensors header",
            bytes.len()
        )));
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    if n > bytes.len() - 8 {
        return Err(bad(format!(
            "header length {n} exceeds the {} bytes given",
            bytes.len()
        )));
    }
    let header: Map<String, Value> = serde_json::from_slice(&bytes[8..8 + n])
        .map_err(|e| bad(format!("header is not a JSON object: {e}")))?;
    let data = &bytes[8 + n..];
    let mut tensors = BTreeMap::new();
    let mut metadata = BTreeMap::new();
    for (name, entry) in header {
        if name == "__metadata__" {
            let m: BTreeMap<String, String> = serde_json::from_value(entry)
                .map_err(|e| bad(format!("__metadata__ must map strings to strings: {e}")))?;
            metadata = m;
            continue;
        }
        let dtype = entry.get("dtype").and_then(Value::as_str);
        if dtype != Some("F32") {
            return Err(bad(format!(
                "tensor {name:?}: dtype {dtype:?}, only F32 is supported"
            )));
        }
        let shape: Vec<i64> = entry
            .get("shape")
            .and_then(|s| serde_json::from_value(s.clone()).ok())
            .ok_or_else(|| bad(format!("tensor {name:?}: bad shape")))?;
        let offsets: [usize; 2] = entry
            .get("data_offsets")
            .and_then(|s| serde_json::from_value(s.clone()).ok())
            .ok_or_else(|| bad(format!("tensor {name:?}: bad data_offsets")))?;
        let numel: i64 = shape.iter().product();
        let [start, end] = offsets;
        if shape.iter().any(|&d| d < 0)
            || start > end
            || end > data.len()
            || (end - start) != numel as usize * 4
        {
            return Err(bad(format!(
                "tensor {name:?}: shape {shape:?} does not match offsets {offsets:?} in {} data bytes",
                data.len()
            )));
        }
        let values: Vec<f32> = data[start..end]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        let t = Tensor::f_from_slice(&values)?
            .f_reshape(&shape)?
            .f_to_device(device)?;
        tensors.insert(name, t);
    }
    Ok(Decoded { tensors, metadata })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_exact_and_corruption_is_an_error() {
        let a = Tensor::from_slice(&[1.5f32, -2.0, f32::MIN_POSITIVE, 3.25e-7]).reshape([2, 2]);
        let b = Tensor::from_slice(&[7f32]);
        let meta = BTreeMap::from([("k".to_string(), "v".to_string())]);
        let bytes = encode(&[("b".into(), &b), ("a".into(), &a)], &meta).unwrap();
        let mut d = decode(&bytes, Device::Cpu).unwrap();
        assert_eq!(d.meta("k").unwrap(), "v");
        let a2 = d.take("a", &[2, 2]).unwrap();
        assert!(a2.equal(&a));
        assert!(d.take("b", &[2]).is_err(), "wrong shape must be rejected");
        assert!(decode(&bytes[..bytes.len() - 1], Device::Cpu).is_err());
        assert!(decode(&bytes[..5], Device::Cpu).is_err());
        let mut junk = bytes.clone();
        junk[9] = b'!';
        assert!(decode(&junk, Device::Cpu).is_err());
    }
}
