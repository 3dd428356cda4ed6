"""The CAE encoder of `model/src/cae.rs` in numpy: a 32x32 workspace in, 16 numbers out.

Architecture (as `model::cae::build_encoder` builds it): three blocks of [3x3 convolution,
padding 1 (4, 8, 16 filters), ReLU, 2x2 max-pool], flatten (channels, rows, columns: torch's
NCHW order) to 256, linear to 16, tanh. The grid's row is y and its column x (`grid[y][x]`,
1 = obstacle), as `env::Grid::to_f32` lays it out for the Rust encoder.

The weights are read from a safetensors file (the `enc_*` tensors of `assets/cae.safetensors`,
built into the extension module; any `hwr-cae-v1` file works). The arithmetic is float64, the
result rounded to float32: it agrees with libtorch's float32 forward to about 1e-6 (the test
`test_latents_match_rust` holds it to 1e-5 on latents recorded from `model::Cae::encode`).
"""

from __future__ import annotations

import json
import struct

import numpy as np

LATENT = 16
GRID = 32
_DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16}


def read_safetensors(data: bytes) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Tensors and metadata of a safetensors file's bytes."""
    if len(data) < 8:
        raise ValueError("not a safetensors file: shorter than its 8-byte header length")
    (n,) = struct.unpack("<Q", data[:8])
    if 8 + n > len(data):
        raise ValueError("not a safetensors file: header runs past the end")
    header = json.loads(data[8 : 8 + n].decode("utf-8"))
    meta = header.pop("__metadata__", {}) or {}
    body = memoryview(data)[8 + n :]
    out = {}
    for name, t in header.items():
        dtype = _DTYPES.get(t["dtype"])
        if dtype is None:
            raise ValueError(f"tensor {name}: unsupported dtype {t['dtype']}")
        a, b = t["data_offsets"]
        out[name] = np.frombuffer(body[a:b], dtype=dtype).reshape(t["shape"]).copy()
    return out, meta


def _conv3x3(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[n, c, h, w] * [o, c, 3, 3] with padding 1 (cross-correlation, as torch's conv2d)."""
    xp = np.pad(x, ((0, 0), (0, 0), (1, 1), (1, 1)))
    win = np.lib.stride_tricks.sliding_window_view(xp, (3, 3), axis=(2, 3))
    return np.einsum("nchwij,ocij->nohw", win, w, optimize=True) + b[None, :, None, None]


def _relu_pool(x: np.ndarray) -> np.ndarray:
    x = np.maximum(x, 0.0)
    n, c, h, w = x.shape
    return x.reshape(n, c, h // 2, 2, w // 2, 2).max(axis=(3, 5))


class Encoder:
    """The encoder half of a CAE file. `encode(grids)` takes [n, 32, 32] (or one [32, 32])."""

    def __init__(self, data: bytes):
        tensors, meta = read_safetensors(data)
        fmt = meta.get("format")
        if fmt != "hwr-cae-v1":
            raise ValueError(f"not hwr-cae-v1 weights (format {fmt!r})")
        try:
            self.convs = [
                (
                    tensors[f"enc_conv{i}.weight"].astype(np.float64),
                    tensors[f"enc_conv{i}.bias"].astype(np.float64),
                )
                for i in range(3)
            ]
            self.linear_w = tensors["enc_linear.weight"].astype(np.float64)
            self.linear_b = tensors["enc_linear.bias"].astype(np.float64)
        except KeyError as e:
            raise ValueError(f"CAE file lacks the encoder tensor {e}") from None
        if self.linear_w.shape != (LATENT, 256):
            raise ValueError(f"enc_linear.weight has shape {self.linear_w.shape}, want (16, 256)")

    @classmethod
    def shipped(cls) -> "Encoder":
        """The shipped `assets/cae.safetensors` (built into the extension module)."""
        from . import _core

        return cls(bytes(_core.cae_weights()))

    @classmethod
    def from_file(cls, path) -> "Encoder":
        with open(path, "rb") as f:
            return cls(f.read())

    def encode(self, grids) -> np.ndarray:
        g = np.asarray(grids)
        one = g.ndim == 2
        if one:
            g = g[None]
        if g.ndim != 3 or g.shape[1:] != (GRID, GRID):
            raise ValueError(f"grids must be [n, 32, 32] or [32, 32], got shape {np.shape(grids)}")
        x = g.astype(np.float64)[:, None]
        for w, b in self.convs:
            x = _relu_pool(_conv3x3(x, w, b))
        z = np.tanh(x.reshape(x.shape[0], -1) @ self.linear_w.T + self.linear_b)
        z = z.astype(np.float32)
        return z[0] if one else z
