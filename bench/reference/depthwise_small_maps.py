"""Reference for `efficientnet::depthwise_as_matrices`: forward + backward of one depthwise
convolution on the small maps of a 64² EfficientNet's last stages, three ways in PyTorch —
libtorch's convolution, a sum of shifted slices, and one (Ho·Wo)×(H·W) matrix per channel
gathered from its filter (what watchlearn does on a CPU) — checked equal, then timed.

Usage: .venv/bin/python bench/reference/depthwise_small_maps.py
"""

import torch, time, torch.nn.functional as F
torch.set_num_threads(1)
def conv(x, w, s, p): return F.conv2d(x, w, stride=s, padding=p, groups=x.shape[1])
def shifted(x, w, s, p):
    N, C, H, W = x.shape; k = w.shape[-1]
    Ho = (H + 2*p - k)//s + 1; Wo = (W + 2*p - k)//s + 1
    xp = F.pad(x, (p, p, p, p))
    out = None
    for i in range(k):
        # rows of xp read: i, i+s, ..., i+s*(Ho-1): skip if all padding
        rows = range(i, i + s*(Ho-1) + 1, s)
        if all(r < p or r >= p + H for r in rows): continue
        for j in range(k):
            cols = range(j, j + s*(Wo-1) + 1, s)
            if all(c < p or c >= p + W for c in cols): continue
            t = xp[:, :, i:i + s*(Ho-1) + 1:s, j:j + s*(Wo-1) + 1:s] * w[:, 0, i, j].view(1, C, 1, 1)
            out = t if out is None else out + t
    return out
def dense(x, w, s, p):
    N, C, H, W = x.shape; k = w.shape[-1]
    Ho = (H + 2*p - k)//s + 1; Wo = (W + 2*p - k)//s + 1
    idx = []; mask = []
    for oy in range(Ho):
        for ox in range(Wo):
            for iy in range(H):
                for ix in range(W):
                    ky = iy - oy*s + p; kx = ix - ox*s + p
                    ok = 0 <= ky < k and 0 <= kx < k
                    idx.append(ky*k + kx if ok else 0); mask.append(1.0 if ok else 0.0)
    idx = torch.tensor(idx); mask = torch.tensor(mask).view(Ho*Wo, H*W)
    M = w.view(C, k*k)[:, idx].view(C, Ho*Wo, H*W) * mask  # C, P, Q
    xf = x.reshape(N, C, H*W)
    y = torch.einsum('ncq,cpq->ncp', xf, M)
    return y.reshape(N, C, Ho, Wo)
def bench(f, x, w, s, p, it=30):
    for _ in range(3):
        xx = x.detach().requires_grad_(); ww = w.detach().requires_grad_()
        y = f(xx, ww, s, p); y.backward(torch.ones_like(y))
    t = time.perf_counter()
    for _ in range(it):
        xx = x.detach().requires_grad_(); ww = w.detach().requires_grad_()
        y = f(xx, ww, s, p); y.backward(torch.ones_like(y))
    return (time.perf_counter() - t) / it * 1000
for (N, C, H, k, s) in [(32,336,4,5,1),(32,336,4,5,2),(32,576,2,5,1),(32,576,2,3,1),(32,240,4,5,1),(32,96,16,5,2),(32,48,32,3,2)]:
    p = k//2
    x = torch.randn(N, C, H, H).contiguous(memory_format=torch.channels_last); w = torch.randn(C, 1, k, k)
    ref = conv(x, w, s, p)
    for f in (shifted, dense): assert torch.allclose(f(x, w, s, p), ref, atol=1e-4), f
    print((N,C,H,k,s), " ".join(f"{f.__name__} {bench(f, x, w, s, p):.2f}ms" for f in (conv, shifted, dense)))
