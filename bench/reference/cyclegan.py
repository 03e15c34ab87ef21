"""Reference for `watchlearn bench translate`: one CycleGAN training step (both generators,
then both discriminators) in PyTorch, written after pytorch-CycleGAN-and-pix2pix
(models/networks.py ResnetGenerator + NLayerDiscriminator, models/cycle_gan_model.py
optimize_parameters): reflection padding, InstanceNorm2d (affine=False), conv bias on,
LSGAN, cycle λ=10, identity 0.5, image pool 50, Adam(2e-4, β=(0.5, 0.999)), normal(0, 0.02)
init. Prints one JSON line with the step time and the parameter counts.

Usage: .venv/bin/python bench/reference/cyclegan.py --size 128 --threads 2
"""

import argparse
import json
import random
import time

import torch
import torch.nn as nn


def resnet_generator(ngf=64, n_blocks=6):
    norm = nn.InstanceNorm2d

    class Block(nn.Module):
        def __init__(self, dim):
            super().__init__()
            self.conv_block = nn.Sequential(
                nn.ReflectionPad2d(1), nn.Conv2d(dim, dim, 3, bias=True), norm(dim), nn.ReLU(True),
                nn.ReflectionPad2d(1), nn.Conv2d(dim, dim, 3, bias=True), norm(dim))

        def forward(self, x):
            return x + self.conv_block(x)

    layers = [nn.ReflectionPad2d(3), nn.Conv2d(3, ngf, 7, bias=True), norm(ngf), nn.ReLU(True)]
    for i in range(2):
        m = 2 ** i
        layers += [nn.Conv2d(ngf * m, ngf * m * 2, 3, stride=2, padding=1, bias=True),
                   norm(ngf * m * 2), nn.ReLU(True)]
    layers += [Block(ngf * 4) for _ in range(n_blocks)]
    for i in range(2):
        m = 2 ** (2 - i)
        layers += [nn.ConvTranspose2d(ngf * m, ngf * m // 2, 3, stride=2, padding=1,
                                      output_padding=1, bias=True),
                   norm(ngf * m // 2), nn.ReLU(True)]
    layers += [nn.ReflectionPad2d(3), nn.Conv2d(ngf, 3, 7), nn.Tanh()]
    return nn.Sequential(*layers)


def patch_discriminator(ndf=64, n_layers=3):
    norm = nn.InstanceNorm2d
    seq = [nn.Conv2d(3, ndf, 4, stride=2, padding=1), nn.LeakyReLU(0.2, True)]
    mult = 1
    for n in range(1, n_layers):
        prev, mult = mult, min(2 ** n, 8)
        seq += [nn.Conv2d(ndf * prev, ndf * mult, 4, stride=2, padding=1, bias=True),
                norm(ndf * mult), nn.LeakyReLU(0.2, True)]
    prev, mult = mult, min(2 ** n_layers, 8)
    seq += [nn.Conv2d(ndf * prev, ndf * mult, 4, stride=1, padding=1, bias=True),
            norm(ndf * mult), nn.LeakyReLU(0.2, True)]
    seq += [nn.Conv2d(ndf * mult, 1, 4, stride=1, padding=1)]
    return nn.Sequential(*seq)


def init_weights(net):
    for m in net.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.normal_(m.weight, 0.0, 0.02)
            if m.bias is not None:
                nn.init.constant_(m.bias, 0.0)


class ImagePool:
    def __init__(self, size):
        self.size, self.images = size, []

    def query(self, images):
        out = []
        for image in images.detach():
            image = image.unsqueeze(0)
            if len(self.images) < self.size:
                self.images.append(image)
                out.append(image)
            elif random.uniform(0, 1) > 0.5:
                i = random.randint(0, self.size - 1)
                out.append(self.images[i].clone())
                self.images[i] = image
            else:
                out.append(image)
        return torch.cat(out, 0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--ngf", type=int, default=64)
    ap.add_argument("--ndf", type=int, default=64)
    ap.add_argument("--blocks", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    random.seed(0)
    blocks = args.blocks if args.blocks is not None else (9 if args.size >= 256 else 6)
    g_a, g_b = resnet_generator(args.ngf, blocks), resnet_generator(args.ngf, blocks)
    d_a, d_b = patch_discriminator(args.ndf), patch_discriminator(args.ndf)
    for net in (g_a, g_b, d_a, d_b):
        init_weights(net)
    opt_g = torch.optim.Adam(list(g_a.parameters()) + list(g_b.parameters()), lr=2e-4,
                             betas=(0.5, 0.999))
    opt_d = torch.optim.Adam(list(d_a.parameters()) + list(d_b.parameters()), lr=2e-4,
                             betas=(0.5, 0.999))
    pool_a, pool_b = ImagePool(50), ImagePool(50)
    mse, l1 = nn.MSELoss(), nn.L1Loss()
    real_a = torch.rand(args.batch, 3, args.size, args.size) * 2 - 1
    real_b = torch.rand(args.batch, 3, args.size, args.size) * 2 - 1

    def gan(pred, real):
        return mse(pred, torch.full_like(pred, 1.0 if real else 0.0))

    def step():
        fake_b = g_a(real_a)
        rec_a = g_b(fake_b)
        fake_a = g_b(real_b)
        rec_b = g_a(fake_a)
        for p in list(d_a.parameters()) + list(d_b.parameters()):
            p.requires_grad_(False)
        opt_g.zero_grad()
        loss_idt_a = l1(g_a(real_b), real_b) * 10 * 0.5
        loss_idt_b = l1(g_b(real_a), real_a) * 10 * 0.5
        loss_g = (gan(d_a(fake_b), True) + gan(d_b(fake_a), True) + l1(rec_a, real_a) * 10
                  + l1(rec_b, real_b) * 10 + loss_idt_a + loss_idt_b)
        loss_g.backward()
        opt_g.step()
        for p in list(d_a.parameters()) + list(d_b.parameters()):
            p.requires_grad_(True)
        opt_d.zero_grad()
        fb = pool_b.query(fake_b)
        loss_d_a = (gan(d_a(real_b), True) + gan(d_a(fb.detach()), False)) * 0.5
        loss_d_a.backward()
        fa = pool_a.query(fake_a)
        loss_d_b = (gan(d_b(real_a), True) + gan(d_b(fa.detach()), False)) * 0.5
        loss_d_b.backward()
        opt_d.step()

    for _ in range(2):
        step()
    t0 = time.perf_counter()
    for _ in range(args.iters):
        step()
    step_ms = (time.perf_counter() - t0) / args.iters * 1000
    count = lambda net: sum(p.numel() for p in net.parameters())
    print(json.dumps({"size": args.size, "batch": args.batch, "threads": args.threads,
                      "blocks": blocks, "train_step_ms": step_ms,
                      "generator_params": count(g_a), "discriminator_params": count(d_a)}))


if __name__ == "__main__":
    main()
