"""Cross-check for `watchlearn bench bc`: a BC training step in PyTorch on the same network shape
(two views, each through torchvision's EfficientNet features at width and depth 0.5 — the
`small` variant's multipliers — global average pool, three linear layers, tanh, MSE, Adam),
with the images channels first, channels last, and the weights channels last as well.
Prints one line per layout.

Usage: .venv/bin/python bench/reference/bc_channels_last.py --threads 2 --batch 32 --size 64
"""

import argparse
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
from torchvision.models.efficientnet import EfficientNet, _efficientnet_conf


def encoder():
    conf, last = _efficientnet_conf("efficientnet_b0", width_mult=0.5, depth_mult=0.5)
    return EfficientNet(conf, 0.2, last_channel=last).features


class Bc(nn.Module):
    def __init__(self, size):
        super().__init__()
        self.encoders = nn.ModuleList([encoder(), encoder()])
        with torch.no_grad():
            width = self.encoders[0](torch.zeros(1, 3, size, size)).shape[1]
        self.head = nn.Sequential(nn.Linear(2 * width, 256), nn.ReLU(), nn.Linear(256, 256),
                                  nn.ReLU(), nn.Linear(256, 4), nn.Tanh())

    def forward(self, views):
        return self.head(torch.cat([e(v).mean((2, 3)) for e, v in zip(self.encoders, views)], 1))


def step_ms(layout, batch, size, iters):
    torch.manual_seed(0)
    model = Bc(size)
    opt = torch.optim.Adam(model.parameters(), 3e-4)
    views = [torch.rand(batch, 3, size, size) for _ in range(2)]
    target = torch.rand(batch, 4) * 2 - 1
    if layout == "weights+images":
        model = model.to(memory_format=torch.channels_last)
    if layout != "channels first":
        views = [v.contiguous(memory_format=torch.channels_last) for v in views]

    def step():
        opt.zero_grad()
        F.mse_loss(model(views), target).backward()
        opt.step()

    for _ in range(2):
        step()
    start = time.perf_counter()
    for _ in range(iters):
        step()
    return (time.perf_counter() - start) / iters * 1000


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--iters", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    for layout in ["channels first", "images channels last", "weights+images"]:
        ms = step_ms(layout, args.batch, args.size, args.iters)
        print(f"{layout}: {ms:.0f} ms per step, {ms / args.batch:.2f} ms per sample", flush=True)


if __name__ == "__main__":
    main()
