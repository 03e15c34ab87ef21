"""Reference for `watchlearn bench keypoints`: the same keypoint network in PyTorch —
torchvision's efficientnet_<variant> features plus a head identical to watchlearn's
(crates/watchlearn-keypoints/src/model.rs): two depthwise-separable blocks at stride 32,
dropout, four (bilinear up, concat skip, 3x3 conv+BN+SiLU) stages with skips from features
5, 3, 2, 1, a bilinear up to the input size, 3x3 conv+BN+SiLU, 1x1 conv to K maps, x255
(--last-block half: the last conv block and the 1x1 at half resolution, then the K maps up).
Times inference (batch 1, eval) and a training step (heat-map MSE, Adam). Prints one JSON line.

Usage: .venv/bin/python bench/reference/keypoint_model.py --size 256 --threads 2
"""

import argparse
import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision

SKIPS = [8, 5, 3, 2, 1]


class Separable(nn.Module):
    def __init__(self, i, o):
        super().__init__()
        self.depthwise = nn.Conv2d(i, i, 3, padding=1, groups=i, bias=False)
        self.bn1 = nn.BatchNorm2d(i)
        self.pointwise = nn.Conv2d(i, o, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(o)

    def forward(self, x):
        x = F.silu(self.bn1(self.depthwise(x)))
        return F.silu(self.bn2(self.pointwise(x)))


class ConvBlock(nn.Module):
    def __init__(self, i, o):
        super().__init__()
        self.conv = nn.Conv2d(i, o, 3, padding=1, bias=False)
        self.bn = nn.BatchNorm2d(o)

    def forward(self, x):
        return F.silu(self.bn(self.conv(x)))


class KeypointNet(nn.Module):
    def __init__(self, variant="b2", keypoints=3, ch=(192, 128, 64, 48, 32, 24), dropout=0.2,
                 last_block="full"):
        super().__init__()
        self.last_block = last_block
        self.features = getattr(torchvision.models, f"efficientnet_{variant}")(weights=None).features
        x = torch.zeros(1, 3, 64, 64)
        chans = []
        for f in self.features:
            x = f(x)
            chans.append(x.shape[1])
        self.bottom = nn.Sequential(Separable(chans[SKIPS[0]], ch[0]), Separable(ch[0], ch[0]))
        self.dropout = nn.Dropout(dropout)
        self.up = nn.ModuleList(ConvBlock(ch[i - 1] + chans[SKIPS[i]], ch[i]) for i in range(1, 5))
        self.full = ConvBlock(ch[4], ch[5])
        self.out = nn.Conv2d(ch[5], keypoints, 1)
        mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
        std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)

    def forward(self, images):
        h, w = images.shape[2:]
        x = (images - self.mean) / self.std
        feats = []
        for f in self.features:
            x = f(x)
            feats.append(x)
        x = self.dropout(self.bottom(feats[SKIPS[0]]))
        for i, block in enumerate(self.up):
            skip = feats[SKIPS[i + 1]]
            x = F.interpolate(x, size=skip.shape[2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], 1))
        if self.last_block == "half":
            x = F.interpolate(self.out(self.full(x)), size=(h, w), mode="bilinear",
                              align_corners=False)
            return x * 255.0
        x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)
        return self.out(self.full(x)) * 255.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variant", default="b2")
    ap.add_argument("--last-block", choices=["full", "half"], default="full")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--train-size", type=int, default=128)
    ap.add_argument("--train-batch", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = KeypointNet(args.variant, last_block=args.last_block)
    model.eval()
    x = torch.rand(1, 3, args.size, args.size)
    with torch.no_grad():
        for _ in range(3):
            model(x)
        t0 = time.perf_counter()
        for _ in range(args.iters):
            model(x)
        infer_ms = (time.perf_counter() - t0) / args.iters * 1000
        def backbone():
            model.features((x - model.mean) / model.std)
        for _ in range(3):
            backbone()
        t0 = time.perf_counter()
        for _ in range(args.iters):
            backbone()
        backbone_ms = (time.perf_counter() - t0) / args.iters * 1000
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    xb = torch.rand(args.train_batch, 3, args.train_size, args.train_size)
    target = torch.rand(args.train_batch, 3, args.train_size, args.train_size) * 255
    def step():
        opt.zero_grad()
        loss = F.mse_loss(model(xb), target)
        loss.backward()
        opt.step()
    for _ in range(2):
        step()
    n = max(3, args.iters // 4)
    t0 = time.perf_counter()
    for _ in range(n):
        step()
    train_ms = (time.perf_counter() - t0) / n * 1000
    print(json.dumps({"variant": args.variant, "size": args.size, "threads": args.threads,
                      "inference_ms": infer_ms, "backbone_ms": backbone_ms, "train_size": args.train_size,
                      "train_batch": args.train_batch, "train_step_ms": train_ms,
                      "torch": torch.__version__}))


if __name__ == "__main__":
    main()
