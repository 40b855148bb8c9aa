#!/usr/bin/env python3
"""Reference checkpoints and outputs for the DeFM / DINOv2 ViT port (models/src/vit.rs).

Pure Python (no torch, no numpy) so that CI can run it anywhere:

1. builds two small ViTs with known pseudo-random weights, laid out exactly like DeFM's
   `defm_vit_s14` (SwiGLU feed-forward, 2 block chunks, state dict under a "model" key) and
   DINOv2's `vit_small` (GELU MLP, plain state dict);
2. writes them as `torch.save` zip checkpoints (the pickle names torch's own rebuild functions,
   through stand-in modules, so PyTorch itself loads these files too);
3. runs DeFM's preprocessing (metric-aware 3 channels, bilinear resize, mean/std) and the
   forward pass in float64 on the float32-rounded weights, and writes the patch tokens.

Usage: vit_reference.py OUT_DIR   (writes OUT_DIR/reference.json and the .pth files)
"""
import collections
import json
import math
import pickle
import struct
import sys
import types
import zipfile

FRAME_H, FRAME_W = 160, 272
DEFM_MEAN = [0.248880, 0.495620, 0.492858]
DEFM_STD = [0.139357, 0.271314, 0.297177]


def f32(v):
    return struct.unpack("<f", struct.pack("<f", v))[0]


class Lcg:
    """64-bit LCG, uniform floats; the weights only need to be fixed and varied."""

    def __init__(self, seed):
        self.s = seed & (2**64 - 1)

    def uniform(self, lo, hi):
        self.s = (self.s * 6364136223846793005 + 1442695040888963407) & (2**64 - 1)
        return lo + (hi - lo) * ((self.s >> 11) / float(2**53))


class T:
    """A row-major float32 tensor: shape + flat values (already rounded to f32)."""

    def __init__(self, shape, values):
        self.shape = list(shape)
        self.v = values


def rand(rng, shape, lo, hi):
    n = 1
    for s in shape:
        n *= s
    return T(shape, [f32(rng.uniform(lo, hi)) for _ in range(n)])


# --- model ---------------------------------------------------------------------------------

def make_weights(cfg, seed):
    rng = Lcg(seed)
    d, p, g = cfg["width"], cfg["patch"], cfg["image"] // cfg["patch"]
    sd = collections.OrderedDict()
    sd["cls_token"] = rand(rng, [1, 1, d], -0.5, 0.5)
    sd["pos_embed"] = rand(rng, [1, 1 + g * g, d], -0.5, 0.5)
    sd["mask_token"] = rand(rng, [1, d], -0.5, 0.5)
    a = 1.0 / math.sqrt(3 * p * p)
    sd["patch_embed.proj.weight"] = rand(rng, [d, 3, p, p], -a, a)
    sd["patch_embed.proj.bias"] = rand(rng, [d], -0.1, 0.1)
    hidden = ffn_hidden(cfg)
    chunk = cfg["depth"] // cfg["block_chunks"] if cfg["block_chunks"] else 0
    for i in range(cfg["depth"]):
        pre = f"blocks.{i // chunk}.{i}." if chunk else f"blocks.{i}."

        def lin(name, n_in, n_out):
            b = 1.0 / math.sqrt(n_in)
            sd[pre + name + ".weight"] = rand(rng, [n_out, n_in], -b, b)
            sd[pre + name + ".bias"] = rand(rng, [n_out], -0.1, 0.1)

        sd[pre + "norm1.weight"] = rand(rng, [d], 0.8, 1.2)
        sd[pre + "norm1.bias"] = rand(rng, [d], -0.1, 0.1)
        lin("attn.qkv", d, 3 * d)
        lin("attn.proj", d, d)
        sd[pre + "ls1.gamma"] = rand(rng, [d], 0.5, 1.0)
        sd[pre + "norm2.weight"] = rand(rng, [d], 0.8, 1.2)
        sd[pre + "norm2.bias"] = rand(rng, [d], -0.1, 0.1)
        if cfg["ffn"] == "swiglu":
            lin("mlp.w12", d, 2 * hidden)
            lin("mlp.w3", hidden, d)
        else:
            lin("mlp.fc1", d, hidden)
            lin("mlp.fc2", hidden, d)
        sd[pre + "ls2.gamma"] = rand(rng, [d], 0.5, 1.0)
    sd["norm.weight"] = rand(rng, [d], 0.8, 1.2)
    sd["norm.bias"] = rand(rng, [d], -0.1, 0.1)
    return sd


def ffn_hidden(cfg):
    h = int(cfg["width"] * cfg["mlp_ratio"])
    if cfg["ffn"] == "swiglu":
        h = (int(h * 2 / 3) + 7) // 8 * 8  # DINOv2's SwiGLUFFNFused
    return h


def block_key(cfg, i, name):
    chunk = cfg["depth"] // cfg["block_chunks"] if cfg["block_chunks"] else 0
    return (f"blocks.{i // chunk}.{i}." if chunk else f"blocks.{i}.") + name


def linear(x, w, b):
    n_out, n_in = w.shape
    rows = [w.v[o * n_in:(o + 1) * n_in] for o in range(n_out)]
    return [[b.v[o] + math.fsum(map(float.__mul__, r, rows[o])) for o in range(n_out)] for r in x]


def layer_norm(x, w, b, eps=1e-6):
    out = []
    for r in x:
        m = math.fsum(r) / len(r)
        var = math.fsum((v - m) ** 2 for v in r) / len(r)
        s = 1.0 / math.sqrt(var + eps)
        out.append([(v - m) * s * w.v[i] + b.v[i] for i, v in enumerate(r)])
    return out


def attention(x, qkv_w, qkv_b, proj_w, proj_b, heads):
    d = len(x[0])
    dh = d // heads
    qkv = linear(x, qkv_w, qkv_b)
    n = len(x)
    out = [[0.0] * d for _ in range(n)]
    for h in range(heads):
        q = [r[h * dh:(h + 1) * dh] for r in qkv]
        k = [r[d + h * dh:d + (h + 1) * dh] for r in qkv]
        v = [r[2 * d + h * dh:2 * d + (h + 1) * dh] for r in qkv]
        scale = 1.0 / math.sqrt(dh)
        for i in range(n):
            s = [math.fsum(map(float.__mul__, q[i], kj)) * scale for kj in k]
            mx = max(s)
            e = [math.exp(z - mx) for z in s]
            tot = math.fsum(e)
            for c in range(dh):
                out[i][h * dh + c] = math.fsum(e[j] * v[j][c] for j in range(n)) / tot
    return linear(out, proj_w, proj_b)


def gelu(v):
    return 0.5 * v * (1.0 + math.erf(v / math.sqrt(2.0)))


def silu(v):
    return v / (1.0 + math.exp(-v))


def forward(cfg, sd, img):
    """img: [3][H][W] normalised input; returns the patch tokens after the final norm."""
    d, p = cfg["width"], cfg["patch"]
    g = cfg["image"] // p
    w, b = sd["patch_embed.proj.weight"], sd["patch_embed.proj.bias"]
    tokens = []
    for gy in range(g):
        for gx in range(g):
            patch = [img[c][gy * p + ky][gx * p + kx] for c in range(3) for ky in range(p) for kx in range(p)]
            tokens.append(patch)
    x = [sd["cls_token"].v[:]] + linear(tokens, T([d, 3 * p * p], w.v), b)
    pos = sd["pos_embed"].v
    x = [[v + pos[i * d + c] for c, v in enumerate(r)] for i, r in enumerate(x)]
    for i in range(cfg["depth"]):
        k = lambda name: sd[block_key(cfg, i, name)]
        h = layer_norm(x, k("norm1.weight"), k("norm1.bias"))
        a = attention(h, k("attn.qkv.weight"), k("attn.qkv.bias"), k("attn.proj.weight"), k("attn.proj.bias"), cfg["heads"])
        x = [[v + k("ls1.gamma").v[c] * a[r][c] for c, v in enumerate(row)] for r, row in enumerate(x)]
        h = layer_norm(x, k("norm2.weight"), k("norm2.bias"))
        if cfg["ffn"] == "swiglu":
            u = linear(h, k("mlp.w12.weight"), k("mlp.w12.bias"))
            hid = ffn_hidden(cfg)
            h = linear([[silu(r[j]) * r[hid + j] for j in range(hid)] for r in u], k("mlp.w3.weight"), k("mlp.w3.bias"))
        else:
            u = linear(h, k("mlp.fc1.weight"), k("mlp.fc1.bias"))
            h = linear([[gelu(v) for v in r] for r in u], k("mlp.fc2.weight"), k("mlp.fc2.bias"))
        x = [[v + k("ls2.gamma").v[c] * h[r][c] for c, v in enumerate(row)] for r, row in enumerate(x)]
    x = layer_norm(x, sd["norm.weight"], sd["norm.bias"])
    return x[1:]


# --- DeFM preprocessing (defm/utils/utils.py: convert_to_3channel_metric) -------------------

def defm_channels(depth):
    l = []
    for v in depth:
        if not math.isfinite(v):
            v = 0.0
        l.append(math.log1p(min(max(v, 0.0), 100.0)))
    lo, hi = min(l), max(l)
    c1 = [v / math.log1p(100.0) for v in l]
    c2 = [min(max(v / math.log1p(9.0), 0.0), 1.0) for v in l]
    c3 = [(v - lo) / (hi - lo) for v in l] if hi > lo else [0.0] * len(l)
    return [c1, c2, c3]


def resize_bilinear(ch, h, w, oh, ow):
    """F.interpolate(mode="bilinear", align_corners=False, antialias=False)."""

    def taps(n_in, n_out):
        out = []
        for i in range(n_out):
            s = max((i + 0.5) * n_in / n_out - 0.5, 0.0)
            i0 = min(int(math.floor(s)), n_in - 1)
            i1 = min(i0 + 1, n_in - 1)
            f = s - i0
            out.append((i0, i1, 1.0 - f, f))
        return out

    ty, tx = taps(h, oh), taps(w, ow)
    img = []
    for (y0, y1, wy0, wy1) in ty:
        row = []
        for (x0, x1, wx0, wx1) in tx:
            row.append(wy0 * (wx0 * ch[y0 * w + x0] + wx1 * ch[y0 * w + x1]) + wy1 * (wx0 * ch[y1 * w + x0] + wx1 * ch[y1 * w + x1]))
        img.append(row)
    return img


def preprocess(depth, image):
    out = []
    for c, ch in enumerate(defm_channels(depth)):
        img = resize_bilinear(ch, FRAME_H, FRAME_W, image, image)
        out.append([[(v - DEFM_MEAN[c]) / DEFM_STD[c] for v in r] for r in img])
    return out


def frame_pattern():
    d = []
    for y in range(FRAME_H):
        for x in range(FRAME_W):
            v = 0.5 + 4.0 * (1.0 + math.sin(0.07 * x + 0.05 * y)) + 2.0 * y / FRAME_H
            if (7 * x + 3 * y) % 97 == 0:
                v = float("nan")
            elif (x + y) % 113 == 0:
                v = 0.0
            elif x == 5:
                v = 150.0
            d.append(f32(v))
    return d


# --- torch.save zip format, without torch ---------------------------------------------------

def _install_fake_torch():
    torch = types.ModuleType("torch")
    utils = types.ModuleType("torch._utils")

    def _rebuild_tensor_v2(*args):
        raise RuntimeError("stand-in only")

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2

    class FloatStorage:
        pass

    FloatStorage.__module__ = "torch"
    FloatStorage.__qualname__ = "FloatStorage"
    torch.FloatStorage = FloatStorage
    torch._utils = utils
    sys.modules.setdefault("torch", torch)
    sys.modules.setdefault("torch._utils", utils)
    return sys.modules["torch"], sys.modules["torch._utils"]


class _Storage:
    def __init__(self, key, n):
        self.key, self.n = key, n


class _Tensor:
    def __init__(self, rebuild, storage, shape):
        self.rebuild, self.storage, self.shape = rebuild, storage, shape

    def __reduce_ex__(self, protocol):
        stride, s = [], 1
        for dim in reversed(self.shape):
            stride.insert(0, s)
            s *= dim
        return (self.rebuild, (self.storage, 0, tuple(self.shape), tuple(stride), False, collections.OrderedDict()))


def save_pth(path, sd, top_level_key=None):
    torch, utils = _install_fake_torch()
    blobs, state = [], collections.OrderedDict()
    for name, t in sd.items():
        st = _Storage(str(len(blobs)), len(t.v))
        blobs.append(struct.pack(f"<{len(t.v)}f", *t.v))
        state[name] = _Tensor(utils._rebuild_tensor_v2, st, t.shape)
    obj = {top_level_key: state} if top_level_key else state

    class P(pickle.Pickler):
        def persistent_id(self, o):
            if isinstance(o, _Storage):
                return ("storage", torch.FloatStorage, o.key, "cpu", o.n)
            return None

    import io
    buf = io.BytesIO()
    P(buf, protocol=2).dump(obj)
    stem = "archive"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        z.writestr(f"{stem}/data.pkl", buf.getvalue())
        z.writestr(f"{stem}/byteorder", "little")
        for i, b in enumerate(blobs):
            z.writestr(f"{stem}/data/{i}", b)
        z.writestr(f"{stem}/version", "3\n")


CONFIGS = [
    # DeFM layout: SwiGLU, chunked blocks, under "model"; the real input size (224 -> 16 x 16).
    dict(name="defm-tiny", ffn="swiglu", width=24, depth=2, heads=2, mlp_ratio=4.0, patch=14, image=224,
         block_chunks=2, top_level_key="model", frames=["pattern"]),
    # DINOv2 layout: GELU MLP, plain blocks, a bare state dict; a small input (56 -> 4 x 4).
    dict(name="dinov2-tiny", ffn="mlp", width=24, depth=2, heads=3, mlp_ratio=4.0, patch=14, image=56,
         block_chunks=0, top_level_key=None, frames=["pattern", "constant"]),
]


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out_dir = sys.argv[1]
    frames = {"pattern": frame_pattern(), "constant": [3.0] * (FRAME_H * FRAME_W)}
    ref = {"frames": {k: [None if math.isnan(v) else v for v in f] for k, f in frames.items()}, "configs": []}
    for i, cfg in enumerate(CONFIGS):
        sd = make_weights(cfg, seed=1000 + i)
        pth = cfg["name"] + ".pth"
        save_pth(f"{out_dir}/{pth}", sd, cfg["top_level_key"])
        outs = [forward(cfg, sd, preprocess(frames[f], cfg["image"])) for f in cfg["frames"]]
        entry = {k: v for k, v in cfg.items()}
        entry.update(pth=pth, ffn_hidden=ffn_hidden(cfg), tokens=[[v for r in o for v in r] for o in outs])
        ref["configs"].append(entry)
    with open(f"{out_dir}/reference.json", "w") as f:
        json.dump(ref, f)


if __name__ == "__main__":
    main()
