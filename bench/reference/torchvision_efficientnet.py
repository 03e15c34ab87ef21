"""Cross-check for watchlearn's EfficientNet: builds torchvision's efficientnet_<variant> with
random weights (random batch-norm statistics too, so that eval-mode BN is not the identity),
runs a fixed input through `features` stage by stage, and writes

  OUT/weights.safetensors   the model's state_dict (torchvision names)
  OUT/features.safetensors  "input" and "stage0" … "stage8" (outputs of features[0..8])

Usage: .venv/bin/python bench/reference/torchvision_efficientnet.py OUT [--variant b2] [--size 64]
"""

import argparse
import os

import torch
import torchvision
from safetensors.torch import save_file


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--variant", default="b2")
    ap.add_argument("--size", type=int, default=64)
    args = ap.parse_args()
    torch.manual_seed(0)
    model = getattr(torchvision.models, f"efficientnet_{args.variant}")(weights=None)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    model.eval()
    x = torch.randn(1, 3, args.size, args.size)
    features = {"input": x}
    with torch.no_grad():
        y = x
        for i, stage in enumerate(model.features):
            y = stage(y)
            features[f"stage{i}"] = y.contiguous()
    os.makedirs(args.out, exist_ok=True)
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    save_file(state, os.path.join(args.out, "weights.safetensors"))
    save_file(features, os.path.join(args.out, "features.safetensors"))
    print(f"torchvision {torchvision.__version__}: efficientnet_{args.variant}, "
          f"{sum(v.numel() for v in state.values())} parameters, input {args.size}x{args.size}")


if __name__ == "__main__":
    main()
