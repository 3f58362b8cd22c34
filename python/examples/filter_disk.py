"""Filters a held-out disk sequence with a trained checkpoint and plots the estimate against the truth.

    python3 python/examples/filter_disk.py CHECKPOINT DATA_DIR [--split test] [--sequence 0] [--out disk.png]

with build/python on PYTHONPATH (see the README's "Python" section).
"""
import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

import dnd

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("checkpoint")
parser.add_argument("data_dir")
parser.add_argument("--split", default="test")
parser.add_argument("--sequence", type=int, default=0)
parser.add_argument("--out", default="disk.png")
args = parser.parse_args()

f = dnd.load_filter(args.checkpoint, split=args.split)
trajectory = dnd.DiskSequences(args.data_dir, args.split)[args.sequence]
t0 = f.first_time
frames = trajectory["frames"].unsqueeze(1)  # (T, 1, 3, S, S): a batch of one sequence
initial = torch.cat([trajectory["position"][t0], trajectory["velocity"][t0]]).unsqueeze(0)
estimate = f.run(frames, initial)[:, 0, :2]  # (T, 2) pixels
truth = trajectory["position"]
error = (estimate[t0:] - truth[t0:]).norm(dim=1)
print(f"{f.name}: RMSE {error.pow(2).mean().sqrt().item():.3f} px over {len(error)} frames")

plt.figure(figsize=(5, 5))
plt.plot(truth[:, 0], truth[:, 1], "k-", label="truth")
plt.plot(estimate[t0:, 0], estimate[t0:, 1], "r.-", label=f.name)
occluded = trajectory["occluded"]
plt.plot(truth[occluded, 0], truth[occluded, 1], "o", mfc="none", mec="gray", label="occluded")
plt.gca().invert_yaxis()
plt.axis("equal")
plt.legend()
plt.title(f"sequence {args.sequence} of {args.split}")
plt.savefig(args.out, dpi=100)
print(f"wrote {args.out}")
