"""Reference outputs of the authors' published networks, computed with TensorFlow from their
ORIGINAL files (checkpoints and the CAE's h5), for the Rust test of `hwr import authors`.

Writes tests/data/authors-reference.json (beside this script's repo): five 32×32 workspaces, the
CAE encoder's 16-number latent of each, eight 20-float observations, and for each of the nine
actors the tanh output before normalisation and the unit action a / (‖a‖ + 1e-7), per row.

The authors' files: the public repository KatharinaHermann/tum-Advanced-DL-for-robotics-RL at
commit f809097 (MIT licence), folders `models/` (the checkpoints and the h5) and `hwr/` (their
code: the Actor and the CAE are built from their own classes). TensorFlow is NOT a dependency of
this project: use a throwaway virtualenv outside the repo. How to run it:

  # 1. the authors' repository as a bare git dir G (the search tool's
  #    `fetch github:KatharinaHermann/tum-Advanced-DL-for-robotics-RL`, or a git clone), then
  mkdir -p /tmp/authors
  git --git-dir=$G archive f80909703bb10146a449c6d14d1e1d9fb137d0a8 models hwr | tar x -C /tmp/authors
  # 2. TensorFlow in a virtualenv outside the project (CPython 3.11)
  python3 -m venv /tmp/tfenv
  /tmp/tfenv/bin/pip install tensorflow==2.22.0 tf-keras==2.22.0 h5py   # the versions used
  # 3. from the repo root
  /tmp/tfenv/bin/python scripts/authors-reference.py /tmp/authors \
      [--safetensors ../shared/authors]   # optional: numpy cross-check of the exported files

The argument is the extracted folder (holding `models/` and `hwr/`), or its `models/` folder
with `hwr/` beside it. Every input file is checked against its git blob id at f809097.

How the networks are built and restored:
- TF_USE_LEGACY_KERAS=1, so `tf.keras` is Keras 2 (tf-keras), the Keras the authors used (their
  h5 says keras 2.3.0-tf): its by-layer-order h5 weight loading for subclassed models and its
  object-graph checkpoint tracking are the ones their files were written with.
- Actor: the authors' `hwr.agents.pointrobo_ddpg.Actor` (tf2rl, which that module imports for the
  DDPG class only, is stubbed), state shape (20,), action high [1, 1], units [400, 300]. Restored
  with `tf.train.Checkpoint(policy=<module with .actor>)`, as their trainer's
  `tf.train.Checkpoint(policy=DDPG)` saved it (variables `policy/actor/l{1,2,3}/{kernel,bias}`);
  the restored values are checked equal to `tf.train.load_checkpoint`'s.
- The tanh output is `tanh(l3(relu(l2(relu(l1(x))))))` with the restored layers. The unit action
  is the authors' own `Actor.__call__` on each observation alone (a batch of one, as their
  evaluation called it), which is the per-row a / (‖a‖ + 1e-7); their call normalises over the
  whole batch, so it is never called on the 8 rows at once. A per-row TF normalisation of the
  tanh output is checked to agree.
- CAE: the authors' `hwr.cae.cae.CAE('max', 16, (32, 32), [4, 8, 16])`, built for (1, 32, 32, 1)
  and `load_weights` of model_num_5_size_8.h5 (weights of the whole autoencoder, encoder and
  decoder, by layer order), as their trainer did; the encoder's weights are checked equal to the
  h5's datasets. Latent = their `CAE.evaluate(grid)`: the grid as a (1, 32, 32, 1) image,
  height = y (grid[y][x], 1 = obstacle).

Numbers: the published actors' tanh outputs are short (‖tanh‖ from 0.0017 to 0.69 on these
observations; their training normalised over a batch of 256, so about 1/16 a row), and the unit
action divides by that, so a float32 rounding of 1e-7 in the tanh output is up to ~6e-5 in the
unit action, and `a / max(‖a‖, ε)` differs from the authors' `a / (‖a‖ + 1e-7)` by as much. The
same inputs through oneDNN or plain Eigen kernels differ by up to 2.4e-7 (tanh), 2.7e-7 (latents)
and 4.3e-5 (unit).
"""

import argparse
import hashlib
import json
import os
import struct
import sys
import types
from pathlib import Path

os.environ.setdefault("TF_USE_LEGACY_KERAS", "1")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")

import numpy as np  # noqa: E402

SOURCE_COMMIT = "f80909703bb10146a449c6d14d1e1d9fb137d0a8"
OUT = Path(__file__).resolve().parent.parent / "tests" / "data" / "authors-reference.json"

# (name, checkpoint under models/) as in ../shared/authors/README.md.
ACTORS = [
    ("medium-none", "benchmarking/1/ckpt-81"),
    ("medium-ct", "benchmarking/2/ckpt-79"),
    ("medium-ct-zigzag-filter", "benchmarking/3/ckpt-79"),
    ("medium-rp", "benchmarking/4/ckpt-79"),
    ("medium-rp-zigzag-filter", "benchmarking/5/ckpt-79"),
    ("empty-none", "benchmarking_empty/1/ckpt-49"),
    ("empty-ct", "benchmarking_empty/2/ckpt-9"),
    ("empty-ct-zigzag-filter", "benchmarking_empty/3/ckpt-9"),
    ("empty-sl", "benchmarking_empty/4/ckpt-9"),
]
CAE_H5 = "cae/model_num_5_size_8.h5"

# git blob ids at f809097 of every file read (git ls-tree HEAD models/...).
BLOBS = {
    "benchmarking/1/ckpt-81.index": "e3ff74248adf7511ce320aefd224d5b3555a33e1",
    "benchmarking/1/ckpt-81.data-00000-of-00002": "77fc550dd80941ba5edbb7de29c7ffee0b011cad",
    "benchmarking/1/ckpt-81.data-00001-of-00002": "f93bcbd76dba1d72bd4515d5c579dddf042f7c2e",
    "benchmarking/2/ckpt-79.index": "b7c9d627335198e7da7e1e6e344800fd5ad4dd80",
    "benchmarking/2/ckpt-79.data-00000-of-00002": "991045df140cfbfc580064a9af2036bae004e9f6",
    "benchmarking/2/ckpt-79.data-00001-of-00002": "bf003331aef161fd6634457d5d029e9f57ac5452",
    "benchmarking/3/ckpt-79.index": "f027f0074126bc99d2351107aa139ecf50a4c2fc",
    "benchmarking/3/ckpt-79.data-00000-of-00002": "ca89389663ed4fc03ae629bd829345a54d4de613",
    "benchmarking/3/ckpt-79.data-00001-of-00002": "bf003331aef161fd6634457d5d029e9f57ac5452",
    "benchmarking/4/ckpt-79.index": "f1f703fb52df7ab4d079da5ce2c0e97ef8e33f52",
    "benchmarking/4/ckpt-79.data-00000-of-00002": "0e4d7b46d7984d34e4429ee639fa6eda353804f4",
    "benchmarking/4/ckpt-79.data-00001-of-00002": "bf003331aef161fd6634457d5d029e9f57ac5452",
    "benchmarking/5/ckpt-79.index": "517bf92b98aaaf03f598e437b3b95fd5b5072f77",
    "benchmarking/5/ckpt-79.data-00000-of-00002": "544a665edd8af6111805849d42f246e3b478599c",
    "benchmarking/5/ckpt-79.data-00001-of-00002": "bf003331aef161fd6634457d5d029e9f57ac5452",
    "benchmarking_empty/1/ckpt-49.index": "caa328be6c5d30a0428f357c2ca477be08a89815",
    "benchmarking_empty/1/ckpt-49.data-00000-of-00002": "c125750cea359d9b38f5a198c2d6753fe1b54ac5",
    "benchmarking_empty/1/ckpt-49.data-00001-of-00002": "d604837c9d058db7655b0dd61542a8ce2b40b536",
    "benchmarking_empty/2/ckpt-9.index": "29be729be074e55483e1670141e7402fa22b23e1",
    "benchmarking_empty/2/ckpt-9.data-00000-of-00002": "5adeac3ac6d2708685b1c5d3e975cb250d774bcb",
    "benchmarking_empty/2/ckpt-9.data-00001-of-00002": "8c667906c8942cad1695f5074043fd54abb3f3aa",
    "benchmarking_empty/3/ckpt-9.index": "f7ee1c8c75f3f3ca35a644025aa2339412b45fb8",
    "benchmarking_empty/3/ckpt-9.data-00000-of-00002": "49cc92c2abc5bcbe516eb1f97a700613d6fb3c0f",
    "benchmarking_empty/3/ckpt-9.data-00001-of-00002": "8c667906c8942cad1695f5074043fd54abb3f3aa",
    "benchmarking_empty/4/ckpt-9.index": "1b8ed6ab603392ab8b7cdd1c995b94cbadb40b84",
    "benchmarking_empty/4/ckpt-9.data-00000-of-00002": "45b26d0b28e27fdeb96ddde46980626f703162d4",
    "benchmarking_empty/4/ckpt-9.data-00001-of-00002": "8c667906c8942cad1695f5074043fd54abb3f3aa",
    CAE_H5: "e5b0155a1877b554fc48bf95b1f281334bde9d3f",
}

SIDE = 32
LATENT = 16
OBS = 20
N_OBS = 8
SEED = 20200922
EPS = 1e-7  # tf.keras.backend.epsilon(), the authors' guard


def git_blob_id(path):
    data = Path(path).read_bytes()
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def locate(folder):
    """(models dir, repo root holding hwr/) from the argument."""
    p = Path(folder).resolve()
    for models, root in ((p / "models", p), (p, p.parent)):
        if (models / CAE_H5).is_file() and (root / "hwr" / "agents" / "pointrobo_ddpg.py").is_file():
            return models, root
    sys.exit(f"{folder}: expected the extracted authors' repo (models/ and hwr/) or its models/ "
             "folder with hwr/ beside it")


def check_blobs(models):
    for rel, want in BLOBS.items():
        f = models / rel
        if not f.is_file():
            sys.exit(f"missing {f}")
        head = f.read_bytes()[:64]
        if head.startswith(b"version https://git-lfs"):
            sys.exit(f"{f} is a Git LFS pointer, not the file")
        got = git_blob_id(f)
        if got != want:
            sys.exit(f"{f}: git blob {got}, expected {want} (commit {SOURCE_COMMIT[:7]})")


def import_authors_code(root):
    """The authors' Actor and CAE classes; tf2rl (used by their DDPG class only) is stubbed."""
    for name, attrs in {
        "tf2rl": {},
        "tf2rl.algos": {},
        "tf2rl.algos.policy_base": {"OffPolicyAgent": type("OffPolicyAgent", (), {})},
        "tf2rl.misc": {},
        "tf2rl.misc.target_update_ops": {"update_target_variables": None},
        "tf2rl.misc.huber_loss": {"huber_loss": None},
    }.items():
        if name not in sys.modules:
            m = types.ModuleType(name)
            m.__dict__.update(attrs)
            sys.modules[name] = m
    sys.path.insert(0, str(root))
    from hwr.agents.pointrobo_ddpg import Actor
    from hwr.cae.cae import CAE
    return Actor, CAE


# ---- fixed inputs --------------------------------------------------------------------------


def rect(g, x0, x1, y0, y1):
    """Obstacle on x in [x0, x1], y in [y0, y1] (inclusive), grid[y][x]."""
    g[y0:y1 + 1, x0:x1 + 1] = 1


def workspaces():
    out = []
    g = np.zeros((SIDE, SIDE), dtype=np.int64)
    out.append(("empty", g))

    g = np.zeros((SIDE, SIDE), dtype=np.int64)
    rect(g, 9, 16, 5, 22)  # tall, off-centre
    out.append(("one-rectangle", g))

    g = np.zeros((SIDE, SIDE), dtype=np.int64)
    rect(g, 0, 5, 0, 2)  # top-left corner (y = 0 rows)
    rect(g, 27, 31, 9, 20)  # on the right border
    rect(g, 7, 19, 28, 31)  # on the bottom border
    rect(g, 12, 15, 11, 14)  # interior square
    out.append(("border-rectangles", g))

    g = np.zeros((SIDE, SIDE), dtype=np.int64)
    rect(g, 2, 8, 19, 30)
    rect(g, 14, 29, 3, 6)
    rect(g, 20, 23, 12, 25)
    rect(g, 0, 3, 0, 9)  # left border
    rect(g, 26, 31, 28, 31)  # bottom-right corner
    out.append(("asymmetric", g))

    # The authors' "random" generator (overlap allowed, 4-5 rectangles of side ~N(8, 1),
    # clipped at the border), with a fixed seed; rows = y.
    rs = np.random.RandomState(SEED)
    g = np.zeros((SIDE, SIDE), dtype=np.int64)
    n = rs.randint(4, 6)
    origin = rs.randint(0, SIDE, size=(n, 2))
    width = rs.normal(8, 1, size=n).astype(int)
    height = rs.normal(8, 1, size=n).astype(int)
    for i in range(n):
        g[origin[i, 0]:origin[i, 0] + height[i], origin[i, 1]:origin[i, 1] + width[i]] = 1
    out.append(("random-overlap", g))

    for name, g in out[1:]:
        assert not np.array_equal(g, g.T), f"{name} is symmetric under x/y transposition"
    return out


def norm_pos(p):
    return np.asarray(p, dtype=np.float64) / (SIDE - 1) * 2.0 - 1.0


def observations(latents, grids):
    rs = np.random.RandomState(SEED + 1)
    rows = [rs.uniform(-1.0, 1.0, size=OBS) for _ in range(N_OBS - 2)]
    # Two from real latents: (workspace index, position (x, y), goal (x, y)), free cells.
    for wi, pos, goal in ((1, (3, 27), (28, 4)), (3, (11, 10), (29, 26))):
        for x, y in (pos, goal):
            assert grids[wi][y][x] == 0
        rows.append(np.concatenate([norm_pos(pos), norm_pos(goal), latents[wi].astype(np.float64)]))
    return np.stack(rows).astype(np.float32)


# ---- TensorFlow ----------------------------------------------------------------------------


def load_actor(tf, Actor, ckpt_path):
    space = types.SimpleNamespace(high=np.ones(2, dtype=np.float32), low=-np.ones(2, dtype=np.float32))
    params = {"agent": {"actor_units": [400, 300], "weight_decay_l1": 0.0, "weight_decay_l2": 0.001}}
    actor = Actor(state_shape=(OBS,), action_space=space, params=params)
    policy = tf.Module()
    policy.actor = actor
    status = tf.train.Checkpoint(policy=policy).restore(str(ckpt_path))
    status.assert_existing_objects_matched()
    status.expect_partial()  # the critic, the targets and the optimisers are not built here
    reader = tf.train.load_checkpoint(str(ckpt_path))
    weights = {}
    for l in (1, 2, 3):
        layer = getattr(actor, f"l{l}")
        for what in ("kernel", "bias"):
            stored = reader.get_tensor(f"policy/actor/l{l}/{what}/.ATTRIBUTES/VARIABLE_VALUE")
            restored = getattr(layer, what).numpy()
            assert stored.dtype == np.float32 and np.array_equal(stored, restored), (ckpt_path, l, what)
            weights[f"actor.l{l}.{what}"] = stored
    meta = {
        "actor_iter": int(reader.get_tensor("policy/actor_optimizer/iter/.ATTRIBUTES/VARIABLE_VALUE")),
        "critic_iter": int(reader.get_tensor("policy/critic_optimizer/iter/.ATTRIBUTES/VARIABLE_VALUE")),
        "actor_learning_rate": float(reader.get_tensor(
            "policy/actor_optimizer/learning_rate/.ATTRIBUTES/VARIABLE_VALUE")),
        "critic_learning_rate": float(reader.get_tensor(
            "policy/critic_optimizer/learning_rate/.ATTRIBUTES/VARIABLE_VALUE")),
        "save_counter": int(reader.get_tensor("save_counter/.ATTRIBUTES/VARIABLE_VALUE")),
    }
    return actor, weights, meta


def actor_outputs(tf, actor, obs):
    """(tanh, unit), each observation run alone (a batch of one, as the authors' evaluation did:
    their call normalises over the whole batch). unit is the authors' own call."""
    tanh, unit = [], []
    for i in range(obs.shape[0]):
        x = tf.constant(obs[i:i + 1])
        tanh.append(tf.nn.tanh(actor.l3(tf.nn.relu(actor.l2(tf.nn.relu(actor.l1(x)))))).numpy())
        unit.append(actor(x).numpy())
    tanh, unit = np.concatenate(tanh), np.concatenate(unit)
    per_row = (tf.constant(tanh) / (tf.norm(tf.constant(tanh), axis=1, keepdims=True) + EPS)).numpy()
    assert np.max(np.abs(unit - per_row)) <= 1e-6, np.max(np.abs(unit - per_row))
    # The 8 rows as one batch give the same tanh to float32 rounding (other matmul kernels).
    batch = tf.nn.tanh(actor.l3(tf.nn.relu(actor.l2(tf.nn.relu(actor.l1(tf.constant(obs))))))).numpy()
    assert np.max(np.abs(batch - tanh)) <= 1e-5, np.max(np.abs(batch - tanh))
    return tanh.astype(np.float32), unit.astype(np.float32), float(np.max(np.abs(unit - per_row))), \
        float(np.max(np.abs(batch - tanh)))


def load_cae(tf, CAE, h5_path):
    import h5py

    cae = CAE(pooling="max", latent_dim=LATENT, input_shape=(SIDE, SIDE), conv_filters=[4, 8, 16])
    cae.build(input_shape=(1, SIDE, SIDE, 1))
    cae.load_weights(filepath=str(h5_path))
    enc = cae._encoder
    weights = {}
    with h5py.File(h5_path, "r") as f:
        for ours, layer, h5name in (("conv1", enc._conv1, "conv2d"), ("conv2", enc._conv2, "conv2d_1"),
                                    ("conv3", enc._conv3, "conv2d_2"), ("dense", enc._dense, "dense")):
            for what in ("kernel", "bias"):
                stored = f[f"encoder/cae/encoder/{h5name}/{what}:0"][()]
                restored = getattr(layer, what).numpy()
                assert np.array_equal(stored, restored), (ours, what)
                weights[f"encoder.{ours}.{what}"] = stored
    return cae, weights


# ---- numpy cross-check of the exported safetensors -------------------------------------------


def read_safetensors(path):
    b = Path(path).read_bytes()
    n = struct.unpack("<Q", b[:8])[0]
    header = json.loads(b[8:8 + n])
    meta = header.pop("__metadata__", {})
    data = b[8 + n:]
    out = {}
    for name, h in header.items():
        assert h["dtype"] == "F32", (path, name)
        s, e = h["data_offsets"]
        out[name] = np.frombuffer(data[s:e], dtype="<f4").reshape(h["shape"]).astype(np.float32)
    return out, meta


def np_actor(w, obs):
    h = np.maximum(obs @ w["actor.l1.kernel"] + w["actor.l1.bias"], 0)
    h = np.maximum(h @ w["actor.l2.kernel"] + w["actor.l2.bias"], 0)
    t = np.tanh(h @ w["actor.l3.kernel"] + w["actor.l3.bias"])
    return t, t / (np.linalg.norm(t, axis=1, keepdims=True) + np.float32(EPS))


def np_encoder(w, grid):
    x = grid.astype(np.float32)[:, :, None]  # H, W, C
    for c in ("conv1", "conv2", "conv3"):
        k, b = w[f"encoder.{c}.kernel"], w[f"encoder.{c}.bias"]
        hgt, wid, _ = x.shape
        p = np.pad(x, ((1, 1), (1, 1), (0, 0)))
        y = np.zeros((hgt, wid, k.shape[3]), dtype=np.float32)
        for dy in range(3):
            for dx in range(3):
                y += p[dy:dy + hgt, dx:dx + wid, :] @ k[dy, dx]
        y = np.maximum(y + b, 0)
        x = y.reshape(hgt // 2, 2, wid // 2, 2, -1).max(axis=(1, 3))
    return np.tanh(x.reshape(-1) @ w["encoder.dense.kernel"] + w["encoder.dense.bias"])


def cross_check(st_dir, actor_weights, actor_meta, cae_weights, grids, latents, obs, results):
    st_dir = Path(st_dir)
    print(f"cross-check against {st_dir}:")
    w, meta = read_safetensors(st_dir / "cae-encoder.safetensors")
    same = set(w) == set(cae_weights) and all(np.array_equal(w[k], cae_weights[k]) for k in w)
    lat = np.stack([np_encoder(w, g) for g in grids])
    print(f"  cae-encoder: tensors equal to the h5's: {same}; source {meta.get('source')}; "
          f"numpy latent vs TF max |diff| {np.max(np.abs(lat - latents)):.3g}")
    worst = 0.0
    for name, _ in ACTORS:
        w, meta = read_safetensors(st_dir / f"{name}.actor.safetensors")
        same = set(w) == set(actor_weights[name]) and all(
            np.array_equal(w[k], actor_weights[name][k]) for k in w)
        m = actor_meta[name]
        meta_ok = (int(meta["actor_iter"]) == m["actor_iter"] and int(meta["critic_iter"]) == m["critic_iter"]
                   and np.float32(meta["actor_learning_rate"]) == np.float32(m["actor_learning_rate"])
                   and np.float32(meta["critic_learning_rate"]) == np.float32(m["critic_learning_rate"]))
        t, u = np_actor(w, obs)
        dt = np.max(np.abs(t - results[name]["tanh"]))
        du = np.max(np.abs(u - results[name]["unit"]))
        worst = max(worst, dt, du)
        print(f"  {name}: tensors equal to the checkpoint's: {same}; metadata matches: {meta_ok} "
              f"({meta.get('source')}); numpy vs TF max |diff| tanh {dt:.3g}, unit {du:.3g}")
    print(f"  actors: worst max |diff| {worst:.3g}")


def dump(v, indent=0):
    """JSON with every list of numbers on one line (floats as repr: exact float32 values)."""
    pad, inner = " " * indent, " " * (indent + 1)
    if isinstance(v, dict):
        items = [f"{inner}{json.dumps(k)}: {dump(x, indent + 1)}" for k, x in v.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(v, list) and v and not all(isinstance(x, (int, float)) for x in v):
        return "[\n" + ",\n".join(inner + dump(x, indent + 1) for x in v) + "\n" + pad + "]"
    return json.dumps(v)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("authors", help="the extracted authors' repo (models/ and hwr/), or its models/")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--safetensors", help="a folder of the exported *.safetensors to cross-check")
    a = ap.parse_args()

    models, root = locate(a.authors)
    check_blobs(models)
    Actor, CAE = import_authors_code(root)
    import tensorflow as tf

    import tf_keras

    dense = tf.keras.layers.Dense.__module__
    assert dense.startswith("tf_keras"), f"tf.keras is not tf-keras (Dense from {dense})"
    print(f"TensorFlow {tf.__version__}, tf-keras {tf_keras.__version__}")
    cae, cae_weights = load_cae(tf, CAE, models / CAE_H5)
    ws = workspaces()
    grids = [g for _, g in ws]
    latents = np.stack([cae.evaluate(g.astype(np.float32)) for g in grids]).astype(np.float32)
    for (name, g), lat in zip(ws, latents):
        t = cae.evaluate(g.T.astype(np.float32))
        print(f"  latent {name}: transposed grid changes it by up to {np.max(np.abs(t - lat)):.3g}")
    obs = observations(latents, grids)

    results, actor_weights, actor_meta = {}, {}, {}
    for name, ckpt in ACTORS:
        actor, weights, meta = load_actor(tf, Actor, models / ckpt)
        tanh, unit, d_norm, d_batch = actor_outputs(tf, actor, obs)
        results[name] = {"checkpoint": f"models/{ckpt}", "tanh": tanh, "unit": unit}
        actor_weights[name], actor_meta[name] = weights, meta
        print(f"  {name} ({ckpt}): {meta}; |authors' call - per-row tf.norm| {d_norm:.3g}, "
              f"|batch of 8 - batch of 1| tanh {d_batch:.3g}")

    def f32(a):
        return [[float(v) for v in row] for row in np.asarray(a, dtype=np.float32)]

    doc = {
        "generated_by": "scripts/authors-reference.py",
        "tensorflow": tf.__version__,
        "source_commit": SOURCE_COMMIT,
        "workspaces": [{"name": n, "grid": [[int(v) for v in row] for row in g]} for n, g in ws],
        "latents": f32(latents),
        "observations": f32(obs),
        "actors": {n: {"checkpoint": r["checkpoint"], "tanh": f32(r["tanh"]), "unit": f32(r["unit"])}
                   for n, r in results.items()},
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w") as f:
        f.write(dump(doc) + "\n")
    print(f"wrote {out}")

    if a.safetensors:
        cross_check(a.safetensors, actor_weights, actor_meta, cae_weights, grids, latents, obs, results)


if __name__ == "__main__":
    main()
