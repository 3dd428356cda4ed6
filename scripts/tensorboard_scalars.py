"""Reads a folder of TensorBoard event folders with TensorBoard's own reader and prints every
scalar as one JSON object: {"<folder>": {"<tag>": [[step, value], ...], ...}, ...}.

Usage: python tensorboard_scalars.py <run>/tb

Each sub-folder is one TensorBoard run (hwr writes `learner`, `evaluator`, `actor-<i>`). It uses
`EventAccumulator`, which is what `tensorboard --logdir` loads a run with, so what it prints is
what TensorBoard would show. tests/tensorboard.rs compares it with the run's JSON lines.
"""

import json
import os
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def main():
    root = sys.argv[1]
    out = {}
    for name in sorted(os.listdir(root)):
        path = os.path.join(root, name)
        if not os.path.isdir(path):
            continue
        acc = EventAccumulator(path, size_guidance={"scalars": 0})
        acc.Reload()
        out[name] = {
            tag: [[e.step, e.value] for e in acc.Scalars(tag)]
            for tag in acc.Tags()["scalars"]
        }
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
