#!/usr/bin/env python3
"""PyTorch reference of m2dm's models, for issue 9's benchmark comparison (m2dm vs PyTorch eager).

Written by us from OUR configs (crates/m2dm-vq/src/{config,encoder,model,quantizer,loss}.rs,
crates/m2dm-diffusion/src/{denoiser/,model,loss,process,sample,bench}.rs,
crates/m2dm-text/src/{word_encoder,vocabulary}.rs): the same layer counts, widths, heads, feed-forward
widths, code width, codebook size, downsampling, token counts and losses. It is a timing reference only: the
weights are fresh, and nothing here is meant to reproduce m2dm's numbers.

Two subcommands mirror `m2dm bench vq` and `m2dm bench diffusion` (same options, same work, same JSON keys where
they correspond); `params` prints the parameter counts of every preset.

    python scripts/bench/torch_reference.py vq --preset tiny --iters 3
    python scripts/bench/torch_reference.py diffusion --preset paper --batch 1 --steps 25 --no-train
    python scripts/bench/torch_reference.py params

What is timed (as the Rust side, see crates/*/src/bench.rs):
- vq train step: forward (encoder, l2 lookup, straight-through, decoder), the loss of eq. 4 (smooth L1
  reconstruction + codebook + η·commitment + δ·orthogonal), backward, one Adam step (lr 1e-4, β (0.9, 0.999),
  L2 weight decay 1e-4, ε 1e-5 as burn's Adam) on a fixed uniform [batch, frames, 263] batch;
- vq tokenise: `m2dm tokenize`'s loop: batches of `--tokenize-batch` items cut to the 196-frame window and to a
  multiple of the rate, padded to the batch's longest, encoder + nearest code, ids read back; after one warm-up
  batch of zeros;
- diffusion sample: text encoding once, then per step one full denoiser forward (the straightforward loop: the
  text projection and every block's cross-attention keys and values are recomputed at every step), the
  mask-and-replace posterior of the jump t → s in log space, and a categorical draw; the last step draws x0;
- diffusion train step: q(x_t | x0) at t ~ U{1..T}, the word encoder and the denoiser (text dropped with
  probability 0.1), VLB + 0.1 · aux loss, backward, one Adam step.

Eager mode, float32, `torch.set_num_threads(2)` unless `--threads`; `--device cuda` for a GPU. Peak memory is the
process's peak RSS (VmHWM of /proc/self/status, reset between parts by writing 5 to /proc/self/clear_refs, as the
Rust side does); on CUDA also torch.cuda.max_memory_allocated.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

RSS_AFTER_IMPORT_MIB = None  # set in main(): the interpreter with torch loaded, before any model

# ---------------------------------------------------------------------------------------------------------------
# Configs (ours: crates/m2dm-vq/src/config.rs, crates/m2dm-diffusion/src/train.rs, denoiser/mod.rs,
# crates/m2dm-text/src/word_encoder.rs)

FEATURE_DIM = 263  # MotionLayout::HUMANML3D.dim()
WINDOW_FRAMES = 196  # MotionLayout::HUMANML3D.window_frames

VQ_PRESETS = {
    # VqVaeConfig::humanml3d(): every field at its default.
    "humanml3d": dict(
        width=512, encoder_layers=4, decoder_layers=4, heads=8, ff_dim=2048, down_rate=4, codebook_size=8192,
        code_dim=512, dropout=0.1,
    ),
    # VqVaeConfig::tiny(263).
    "tiny": dict(
        width=64, encoder_layers=2, decoder_layers=2, heads=4, ff_dim=128, down_rate=4, codebook_size=256,
        code_dim=8, dropout=0.0,
    ),
}
VQ_PRESETS["paper"] = VQ_PRESETS["humanml3d"]
VQ_COMMON = dict(
    feature_dim=FEATURE_DIM, l2_normalize=True, orthogonal_regularizer=True, commitment_weight=0.02,
    orthogonal_weight=10.0,
)

DIFFUSION_PRESETS = {
    # DiffusionTrainConfig::paper(): word encoder width 512 (2 layers, 4 heads, ff 4·512, 32 words, dropout 0.1),
    # denoiser 12 layers, 8 heads, width 512, MLP 2048, 49 tokens, dropout 0; lr 2e-4.
    "paper": dict(
        text=dict(dim=512, layers=2, heads=4, max_words=32, dropout=0.1),
        denoiser=dict(dim=512, layers=12, heads=8, ff_dim=2048, max_tokens=49, dropout=0.0),
        lr=2e-4, codes=8192,
    ),
    # DiffusionTrainConfig::tiny(): word encoder width 64, denoiser width 64, 2 layers, 4 heads, MLP 128; lr 1e-3.
    "tiny": dict(
        text=dict(dim=64, layers=2, heads=4, max_words=32, dropout=0.1),
        denoiser=dict(dim=64, layers=2, heads=4, ff_dim=128, max_tokens=49, dropout=0.0),
        lr=1e-3, codes=256,
    ),
}
DIFFUSION_PRESETS["humanml3d"] = DIFFUSION_PRESETS["paper"]
AUX_WEIGHT = 0.1
TEXT_DROP = 0.1
WEIGHT_DECAY = 0.0
# ScheduleConfig defaults.
SCHEDULE = dict(steps=100, alpha_bar_start=0.99999, alpha_bar_end=0.000009, gamma_bar_start=0.000009, gamma_bar_end=0.9)

# m2dm_diffusion::bench::CAPTIONS
CAPTIONS = [
    "a person walks forward",
    "someone waves with their left hand",
    "a man jumps up and down twice",
    "a woman slowly walks backward and then turns left",
    "the person squats down and stands back up",
    "a figure kicks with the right leg",
    "a human runs forward quickly",
    "a person raises both arms above the head and then claps",
]

LOG_ZERO = -70.0  # process.rs
NEGLIGIBLE_LOG_PROB = LOG_ZERO / 2.0
INIT_STD = 0.02


# ---------------------------------------------------------------------------------------------------------------
# Memory and timing


def peak_rss_mib() -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def reset_peak_rss() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def timing(seconds: list[float], rate: str = "per_second") -> dict:
    s = sorted(seconds)
    median = statistics.median(s)
    return {
        "iters": len(s), "median_s": median, "mean_s": sum(s) / len(s), "min_s": s[0], "max_s": s[-1],
        rate: 1.0 / max(median, sys.float_info.min),
    }


def per_item(t: dict, n: int, rate: str) -> dict:
    out = {k: t[k] / n for k in ("median_s", "mean_s", "min_s", "max_s")}
    out["iters"] = t["iters"]
    out[rate] = n / max(t["median_s"], sys.float_info.min)
    return out


def num_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


class Device:
    def __init__(self, name: str):
        self.device = torch.device(name)
        self.cuda = self.device.type == "cuda"

    def sync(self):
        if self.cuda:
            torch.cuda.synchronize(self.device)

    def memory(self) -> dict:
        out = {"peak_rss_mib": peak_rss_mib()}
        if self.cuda:
            out["cuda_max_allocated_mib"] = torch.cuda.max_memory_allocated(self.device) / 2**20
            out["cuda_max_reserved_mib"] = torch.cuda.max_memory_reserved(self.device) / 2**20
        return out

    def reset_memory(self) -> bool:
        if self.cuda:
            torch.cuda.reset_peak_memory_stats(self.device)
        return reset_peak_rss()


def transformer(dim: int, ff: int, heads: int, layers: int, dropout: float) -> nn.TransformerEncoder:
    """burn's TransformerEncoder with norm_first: pre-norm layers, GELU feed-forward, dropout on attention weights,
    the feed-forward's hidden layer and both residual branches, LayerNorm ε 1e-5; no final norm."""
    layer = nn.TransformerEncoderLayer(
        dim, heads, ff, dropout, activation="gelu", layer_norm_eps=1e-5, batch_first=True, norm_first=True
    )
    # No nested tensors: the padded positions are computed, as on the Rust side.
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


# ---------------------------------------------------------------------------------------------------------------
# VQ-VAE (crates/m2dm-vq)


def stage_factors(rate: int) -> list[int]:
    factors, rest = [], max(rate, 1)
    while rest % 2 == 0:
        factors.append(2)
        rest //= 2
    if rest > 1:
        factors.append(rest)
    return factors


def pad_mask(lengths: list[int], size: int, device) -> torch.Tensor:
    """[batch, size], True at padding (built on the host and uploaded, as sequence.rs)."""
    return torch.tensor([[t >= n for t in range(size)] for n in lengths], dtype=torch.bool).to(device)


def zero_padding(x: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
    return x.masked_fill(pad.unsqueeze(2), 0.0)


def sinusoids(length: int, width: int, device) -> torch.Tensor:
    """[1, len, width]: sin at even channels, cos at odd, frequency exp(−(2·⌊c/2⌋/width)·ln 10000)."""
    p = torch.arange(length, dtype=torch.float64)[:, None]
    c = torch.arange(width)
    angle = p * torch.exp(-(2.0 * (c // 2).double() / width) * math.log(10000.0))
    values = torch.where(c % 2 == 0, angle.sin(), angle.cos())
    return values.float().unsqueeze(0).to(device)


def l2_normalize(x: torch.Tensor) -> torch.Tensor:
    return x / x.square().sum(-1, keepdim=True).clamp_min(1e-12).sqrt()


class MotionEncoder(nn.Module):
    def __init__(self, c: dict):
        super().__init__()
        w = c["width"]
        self.factors = stage_factors(c["down_rate"])
        self.input = nn.Linear(c["feature_dim"], w)
        # Our TemporalConv is a Conv1d (kernel 2s, stride s, zero padding ⌊s/2⌋ | ⌈s/2⌉) computed as a Linear over
        # unfolded windows; here it is PyTorch's Conv1d (same parameter count, same function).
        self.down = nn.ModuleList(nn.Conv1d(w, w, 2 * s, stride=s) for s in self.factors)
        self.transformer = transformer(w, c["ff_dim"], c["heads"], c["encoder_layers"], c["dropout"])
        self.norm = nn.LayerNorm(w)
        self.output = nn.Linear(w, c["code_dim"])

    def forward(self, features: torch.Tensor, lengths: list[int]) -> torch.Tensor:
        device = features.device
        length = features.shape[1]
        valid = list(lengths)
        frame_pad = pad_mask(valid, length, device)
        features = zero_padding(features, frame_pad)
        h = zero_padding(self.input(features), frame_pad)
        for conv, s in zip(self.down, self.factors):
            h = F.pad(h.transpose(1, 2), (s // 2, s - s // 2))
            h = F.gelu(conv(h)).transpose(1, 2)
            length //= s
            valid = [-(-n // s) for n in valid]
            h = zero_padding(h, pad_mask(valid, length, device))
        tokens, width = h.shape[1], h.shape[2]
        pad = pad_mask(valid, tokens, device)
        h = h + sinusoids(tokens, width, device)
        h = self.transformer(h, src_key_padding_mask=pad)
        return zero_padding(self.output(self.norm(h)), pad)


class MotionDecoder(nn.Module):
    def __init__(self, c: dict):
        super().__init__()
        w = c["width"]
        self.factors = stage_factors(c["down_rate"])
        self.input_scale = math.sqrt(c["code_dim"]) if c["l2_normalize"] else 1.0
        self.input = nn.Linear(c["code_dim"], w)
        self.transformer = transformer(w, c["ff_dim"], c["heads"], c["decoder_layers"], c["dropout"])
        self.norm = nn.LayerNorm(w)
        self.up = nn.ModuleList(nn.Conv1d(w, w, 3, padding=1) for _ in self.factors)
        self.output = nn.Linear(w, c["feature_dim"])

    def forward(self, latents: torch.Tensor, token_lengths: list[int]) -> torch.Tensor:
        device = latents.device
        tokens = latents.shape[1]
        valid = list(token_lengths)
        pad = pad_mask(valid, tokens, device)
        latents = zero_padding(latents, pad)
        h = zero_padding(self.input(latents * self.input_scale), pad)
        h = h + sinusoids(tokens, h.shape[2], device)
        h = self.transformer(h, src_key_padding_mask=pad)
        h = zero_padding(self.norm(h), pad)
        length = tokens
        for conv, s in zip(self.up, reversed(self.factors)):
            h = h.repeat_interleave(s, dim=1)  # nearest-neighbour upsampling
            length *= s
            valid = [n * s for n in valid]
            h = zero_padding(F.gelu(conv(h.transpose(1, 2))).transpose(1, 2), pad_mask(valid, length, device))
        return zero_padding(self.output(h), pad_mask(valid, length, device))


class VqVae(nn.Module):
    def __init__(self, c: dict):
        super().__init__()
        self.c = c
        self.encoder = MotionEncoder(c)
        self.decoder = MotionDecoder(c)
        self.codebook = nn.Parameter(torch.randn(c["codebook_size"], c["code_dim"]) / math.sqrt(c["code_dim"]))

    def rate(self) -> int:
        return self.c["down_rate"]

    def quantize(self, z: torch.Tensor):
        b, t, d = z.shape
        latents = l2_normalize(z.reshape(b * t, d))
        table = self.codebook.detach()
        with torch.no_grad():
            zn, cn = l2_normalize(latents.detach()), l2_normalize(table)
            score = 2.0 * zn @ cn.t() - cn.square().sum(1)[None]  # nearest_codes_euclidean on the sphere
            ids = score.argmax(1)
        codes = l2_normalize(self.codebook[ids])
        return ids.reshape(b, t), latents.reshape(b, t, d), codes.reshape(b, t, d)

    def forward(self, features: torch.Tensor, lengths: list[int]):
        c = self.c
        device = features.device
        frames = features.shape[1]
        frame_pad = pad_mask(lengths, frames, device)
        token_lengths = [-(-n // self.rate()) for n in lengths]
        token_pad = pad_mask(token_lengths, frames // self.rate(), device)
        target = zero_padding(features, frame_pad)
        z = self.encoder(target, lengths)
        ids, latents, codes = self.quantize(z)
        straight = latents + (codes - latents).detach()
        recon = zero_padding(self.decoder(straight, token_lengths), frame_pad)
        valid_frames, valid_tokens = sum(lengths), sum(token_lengths)
        dim, d = features.shape[2], latents.shape[2]
        per_frame = F.smooth_l1_loss(recon, target, reduction="none", beta=1.0).sum(2)
        reconstruction = per_frame.masked_fill(frame_pad, 0.0).sum() / (valid_frames * dim)

        def token_mean(sq):
            return sq.sum(2).masked_fill(token_pad, 0.0).sum() / (valid_tokens * d)

        codebook_term = token_mean((latents.detach() - codes).square())
        commitment = token_mean((latents - codes.detach()).square())
        k = float(c["codebook_size"])
        normalized = l2_normalize(self.codebook)
        trace = normalized.square().sum()
        gram = normalized.t() @ normalized  # [d, d], never the K × K product
        orth_raw = gram.square().sum() - 2.0 * trace + k
        floor = max(k * k / d - k, 0.0)
        orthogonal = (orth_raw - floor) / (k * k)
        total = reconstruction + codebook_term + commitment * c["commitment_weight"]
        if c["orthogonal_regularizer"]:
            total = total + orthogonal * c["orthogonal_weight"]
        indices = ids.masked_fill(token_pad, c["codebook_size"])
        return recon, indices, total

    def encode_ids(self, features: torch.Tensor, lengths: list[int]) -> list[list[int]]:
        frames = features.shape[1]
        token_lengths = [-(-n // self.rate()) for n in lengths]
        token_pad = pad_mask(token_lengths, frames // self.rate(), features.device)
        ids, _, _ = self.quantize(self.encoder(features, lengths))
        rows = ids.masked_fill(token_pad, self.c["codebook_size"]).tolist()
        return [row[:n] for row, n in zip(rows, token_lengths)]


def vq_config(preset: str) -> dict:
    return {**VQ_COMMON, **VQ_PRESETS[preset]}


def vq_train_step(args, dev: Device) -> dict:
    c = vq_config(args.preset)
    torch.manual_seed(args.seed)
    model = VqVae(c).to(dev.device).train()
    optim = torch.optim.Adam(model.parameters(), lr=1e-4, betas=(0.9, 0.999), eps=1e-5, weight_decay=1e-4)
    gen = torch.Generator().manual_seed(args.seed)
    x = (torch.rand(args.batch, args.frames, c["feature_dim"], generator=gen) * 2 * 1.732 - 1.732).to(dev.device)
    lengths = [args.frames] * args.batch
    times, last_loss = [], float("nan")
    for i in range(args.warmup + args.iters):
        started = time.perf_counter()
        _, _, loss = model(x, lengths)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        dev.sync()
        elapsed = time.perf_counter() - started
        if i >= args.warmup:
            times.append(elapsed)
        if i + 1 == args.warmup + args.iters:
            last_loss = float(loss.detach())
    t = timing(times, "steps_per_s")
    return {
        "batch": args.batch, "frames": args.frames, "params": num_params(model), "warmup": args.warmup,
        **{k: t[k] for k in ("iters", "median_s", "mean_s", "min_s", "max_s", "steps_per_s")},
        "last_loss": last_loss, **dev.memory(),
    }


MIN_FRAMES, MAX_FRAMES_EXCLUSIVE, FPS = 40, 200, 20  # MotionLayout::HUMANML3D


def caption_span(line: str):
    """None for a whole-clip caption (`0.0#0.0` or `nan#nan`), else (start_s, end_s) (dataset/texts.rs)."""
    parts = line.rstrip("\n").split("#")
    if len(parts) < 4:
        return None
    try:
        start, end = float(parts[-2]), float(parts[-1])
    except ValueError:
        return None
    if math.isnan(start) or math.isnan(end) or (start == 0.0 and end == 0.0):
        return None
    return start, end


def load_dataset(root: Path) -> list[tuple[np.ndarray, bool]]:
    """The items `m2dm tokenize` encodes for every split of a HumanML3D-layout directory (dataset/loader.rs):
    clips of 40..199 frames normalised with DIR/Mean.npy and Std.npy, one item per clip with a whole-clip caption,
    one per sub-clip caption `floor(start·20)..floor(end·20)` of 40..199 frames."""
    mean, std = np.load(root / "Mean.npy").astype(np.float32), np.load(root / "Std.npy").astype(np.float32)
    items = []
    for split in ("train", "val", "test"):
        split_file = root / f"{split}.txt"
        if not split_file.exists():
            continue
        for clip_id in (line.strip() for line in split_file.read_text().splitlines()):
            path = root / "new_joint_vecs" / f"{clip_id}.npy"
            if not clip_id or not path.exists():
                continue
            x = np.load(path).astype(np.float32)
            if x.ndim != 2 or x.shape[1] != FEATURE_DIM or not np.isfinite(x).all():
                continue
            frames = x.shape[0]
            if not MIN_FRAMES <= frames < MAX_FRAMES_EXCLUSIVE:
                continue
            x = (x - mean) / std
            texts = root / "texts" / f"{clip_id}.txt"
            lines = [line for line in texts.read_text().splitlines() if line.strip()] if texts.exists() else []
            spans = [caption_span(line) for line in lines]
            if any(span is None for span in spans):
                items.append((x, True))
            for span in spans:
                if span is None:
                    continue
                a = min(max(math.floor(span[0] * FPS), 0), frames)
                b = min(max(math.floor(span[1] * FPS), 0), frames)
                if b > a and MIN_FRAMES <= b - a < MAX_FRAMES_EXCLUSIVE:
                    items.append((x[a:b], False))
    return items


def dataset_items(args, seed: int) -> tuple[str, list[tuple[np.ndarray, bool]]]:
    """The motions to tokenise: a dataset directory's items (as m2dm loads them), or `--clips` synthetic
    unit-variance features of random lengths 40..199."""
    if args.data:
        items = load_dataset(Path(args.data))
        if not items:
            raise SystemExit(f"no items to tokenise in {args.data}")
        return str(args.data), items
    rng = np.random.default_rng(seed)
    lengths = rng.integers(MIN_FRAMES, MAX_FRAMES_EXCLUSIVE, size=args.clips)
    items = [(rng.uniform(-1.732, 1.732, size=(n, FEATURE_DIM)).astype(np.float32), True) for n in lengths]
    return f"synthetic ({args.clips} random clips of 40..199 frames in memory)", items


def vq_tokenize(args, dev: Device) -> dict:
    c = vq_config(args.preset)
    torch.manual_seed(args.seed)
    model = VqVae(c).to(dev.device).eval()
    source, items = dataset_items(args, args.seed)
    rate, batch = model.rate(), max(args.tokenize_batch, 1)
    frames = max(WINDOW_FRAMES // rate, 1) * rate
    with torch.inference_mode():
        model.encode_ids(torch.zeros(batch, frames, c["feature_dim"], device=dev.device), [frames] * batch)
        dev.sync()
        started = time.perf_counter()
        count, clips, tokens = 0, 0, 0
        for start in range(0, len(items), batch):
            chunk = items[start:start + batch]
            lengths = [(min(len(x), WINDOW_FRAMES) // rate) * rate for x, _ in chunk]
            longest = max(lengths)
            if longest == 0:
                continue
            x = np.zeros((len(chunk), longest, c["feature_dim"]), dtype=np.float32)
            for b, ((item, _), n) in enumerate(zip(chunk, lengths)):
                x[b, :n] = item[:n]
            ids = model.encode_ids(torch.from_numpy(x).to(dev.device), lengths)
            count += len(ids)
            clips += sum(whole for _, whole in chunk)
            tokens += sum(len(r) for r in ids)
        dev.sync()
        seconds = max(time.perf_counter() - started, sys.float_info.min)
    return {
        "batch": batch, "clips": clips, "items": count, "tokens": tokens, "seconds": seconds,
        "clips_per_s": clips / seconds, "items_per_s": count / seconds, "tokens_per_s": tokens / seconds,
        "source": source, **dev.memory(),
    }


def bench_vq(args, dev: Device) -> dict:
    if args.frames % 4:
        raise SystemExit(f"--frames {args.frames} is not a multiple of the downsampling rate 4")
    print(f"timing the {args.preset} VQ-VAE training step at [{args.batch}, {args.frames}, {FEATURE_DIM}] on "
          f"torch {dev.device}: {args.warmup} warm-up + {args.iters} timed steps", file=sys.stderr)
    step = vq_train_step(args, dev)
    print(f"train step: median {step['median_s']:.4f} s ({step['params']} parameters)", file=sys.stderr)
    tokenize = None
    if not args.no_tokenize:
        tokenize = vq_tokenize(args, dev)
        print(f"tokenise: {tokenize['items']} items in {tokenize['seconds']:.2f} s", file=sys.stderr)
    return {
        "bench": "vq", "backend": f"torch-{dev.device.type}", "torch": torch.__version__,
        "threads": torch.get_num_threads(), "preset": "tiny" if args.preset == "tiny" else "humanml3d",
        "train_step": step, "tokenize": tokenize, **dev.memory(),
    }


# ---------------------------------------------------------------------------------------------------------------
# Word encoder (crates/m2dm-text/src/{vocabulary,word_encoder}.rs)


def split_words(text: str) -> list[str]:
    chars = [("'" if ch == "\u2019" else ch) for ch in text]
    words, current = [], ""
    for i, ch in enumerate(chars):
        if ch.isalnum():
            current += ch.lower()
        elif ch == "'" and current and i + 1 < len(chars) and chars[i + 1].isalnum():
            current += "'"
        elif current:
            words.append(current)
            current = ""
    if current:
        words.append(current)
    return words


class Vocabulary:
    def __init__(self, captions: list[str], min_count: int = 1):
        counts = Counter(w for c in captions for w in split_words(c))
        kept = sorted(((w, n) for w, n in counts.items() if n >= max(min_count, 1)), key=lambda p: (-p[1], p[0]))
        self.words = ["<pad>", "<unk>"] + [w for w, _ in kept]
        self.index = {w: i for i, w in enumerate(self.words)}

    def __len__(self):
        return len(self.words)

    def ids(self, text: str) -> list[int]:
        return [self.index.get(w, 1) for w in split_words(text)]


class WordEncoder(nn.Module):
    def __init__(self, vocabulary: Vocabulary, dim: int, layers: int, heads: int, max_words: int, dropout: float):
        super().__init__()
        self.vocabulary, self.dim, self.max_words = vocabulary, dim, max_words
        self.embedding = nn.Embedding(len(vocabulary), dim)
        self.position = nn.Parameter(torch.randn(max_words, dim) * INIT_STD)
        nn.init.normal_(self.embedding.weight, 0.0, INIT_STD)
        self.dropout = nn.Dropout(dropout)
        self.transformer = transformer(dim, 4 * dim, heads, layers, dropout)
        self.norm = nn.LayerNorm(dim)

    def encode(self, texts: list[str], device):
        rows = [self.vocabulary.ids(t)[: self.max_words] for t in texts]
        length = max(len(r) for r in rows)
        ids = torch.tensor([r + [0] * (length - len(r)) for r in rows], dtype=torch.long).to(device)
        padding = torch.tensor([[i >= len(r) for i in range(length)] for r in rows], dtype=torch.bool).to(device)
        x = self.dropout(self.embedding(ids) + self.position[:length].unsqueeze(0))
        x = self.transformer(x, src_key_padding_mask=padding)
        tokens = self.norm(x).masked_fill(padding.unsqueeze(2), 0.0)
        counts = (~padding).float().sum(1, keepdim=True)
        pooled = tokens.sum(1) / counts
        return tokens, padding, pooled


# ---------------------------------------------------------------------------------------------------------------
# Denoiser (crates/m2dm-diffusion/src/denoiser/{mod,block}.rs)


def normal_linear(i: int, o: int) -> nn.Linear:
    layer = nn.Linear(i, o)
    nn.init.normal_(layer.weight, 0.0, INIT_STD)
    nn.init.normal_(layer.bias, 0.0, INIT_STD)
    return layer


def normal_attention(dim: int, heads: int, dropout: float) -> nn.MultiheadAttention:
    mha = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
    for p in mha.parameters():
        nn.init.normal_(p, 0.0, INIT_STD)
    return mha


class AdaLayerNorm(nn.Module):
    """LN(x) · (1 + scale) + shift, LN without affine parameters, [scale, shift] = Linear(time)."""

    def __init__(self, dim: int):
        super().__init__()
        self.modulation = normal_linear(dim, 2 * dim)

    def forward(self, x, time):
        scale, shift = self.modulation(time).unsqueeze(1).chunk(2, dim=2)
        return F.layer_norm(x, (x.shape[-1],), eps=1e-5) * (1.0 + scale) + shift


class DenoiserBlock(nn.Module):
    def __init__(self, dim: int, heads: int, ff: int, dropout: float):
        super().__init__()
        self.norm_self = AdaLayerNorm(dim)
        self.self_attention = normal_attention(dim, heads, dropout)
        self.norm_cross = AdaLayerNorm(dim)
        self.cross_attention = normal_attention(dim, heads, dropout)
        self.norm_mlp = nn.LayerNorm(dim, eps=1e-5)
        self.mlp_in = normal_linear(dim, ff)
        self.mlp_out = normal_linear(ff, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x, time, context, context_padding):
        h = self.norm_self(x, time)
        x = x + self.dropout(self.self_attention(h, h, h, need_weights=False)[0])
        h = self.norm_cross(x, time)
        # Keys and values of the text are computed here, at every call.
        a = self.cross_attention(h, context, context, key_padding_mask=context_padding, need_weights=False)[0]
        x = x + self.dropout(a)
        h = self.mlp_out(F.gelu(self.mlp_in(self.norm_mlp(x))))
        return x + self.dropout(h)


def timestep_sinusoid(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.tensor([math.exp(-math.log(10000.0) * i / (half - 1)) for i in range(half)], dtype=torch.float32)
    angles = t.float().unsqueeze(1) * freqs.to(t.device).unsqueeze(0)
    return torch.cat([angles.sin(), angles.cos()], 1)


class Denoiser(nn.Module):
    def __init__(self, num_codes: int, text_dim: int, dim: int, layers: int, heads: int, ff_dim: int,
                 max_tokens: int, dropout: float):
        super().__init__()
        self.num_codes, self.dim, self.max_tokens = num_codes, dim, max_tokens
        self.token_embedding = nn.Embedding(num_codes + 2, dim)
        nn.init.normal_(self.token_embedding.weight, 0.0, INIT_STD)
        self.position = nn.Parameter(torch.randn(max_tokens, dim) * INIT_STD)
        self.time_in = normal_linear(dim, dim)
        self.time_out = normal_linear(dim, dim)
        self.text_projection = normal_linear(text_dim, dim)
        self.null_text = nn.Parameter(torch.randn(dim) * INIT_STD)
        self.blocks = nn.ModuleList(DenoiserBlock(dim, heads, ff_dim, dropout) for _ in range(layers))
        self.norm = nn.LayerNorm(dim)
        self.logits = normal_linear(dim, num_codes + 1)

    def context(self, text_tokens, text_padding, drop):
        batch, length, _ = text_tokens.shape
        device = text_tokens.device
        projected = self.text_projection(text_tokens)
        null = self.null_text.reshape(1, 1, self.dim)
        if length > 1:
            null = torch.cat([null, torch.zeros(1, length - 1, self.dim, device=device)], 1)
        tokens = torch.where(drop.reshape(batch, 1, 1), null.expand(batch, length, self.dim), projected)
        null_padding = (torch.arange(length, device=device) > 0).unsqueeze(0).expand(batch, length)
        padding = torch.where(drop.reshape(batch, 1), null_padding, text_padding)
        return tokens, padding

    def forward(self, x_t, t, text_tokens, text_padding, drop):
        """log p(x0 | x_t, t, text) [batch, N, K + 1]; the text's part is recomputed at every call."""
        context, padding = self.context(text_tokens, text_padding, drop)
        n = x_t.shape[1]
        x = self.token_embedding(x_t) + self.position[:n].unsqueeze(0)
        time = F.silu(self.time_out(F.silu(self.time_in(timestep_sinusoid(t, self.dim)))))
        for block in self.blocks:
            x = block(x, time, context, padding)
        return F.log_softmax(self.logits(self.norm(x)), 2)


class TextToTokens(nn.Module):
    def __init__(self, preset: str, codes: int):
        super().__init__()
        p = DIFFUSION_PRESETS[preset]
        self.vocabulary = Vocabulary(CAPTIONS)  # bench_config: the vocabulary of CAPTIONS, min count 1
        t, d = p["text"], p["denoiser"]
        self.text = WordEncoder(self.vocabulary, t["dim"], t["layers"], t["heads"], t["max_words"], t["dropout"])
        self.denoiser = Denoiser(codes, t["dim"], d["dim"], d["layers"], d["heads"], d["ff_dim"], d["max_tokens"],
                                 d["dropout"])

    def params(self) -> dict:
        den, text = num_params(self.denoiser), num_params(self.text)
        return {"denoiser": den, "text_encoder": text, "total": den + text}


# ---------------------------------------------------------------------------------------------------------------
# The mask-and-replace process (crates/m2dm-diffusion/src/{schedule,process}.rs), uniform base schedule


def clamped_ln(x: float) -> float:
    return max(math.log(x), LOG_ZERO) if x > 0.0 else LOG_ZERO


class Schedule:
    """The base linear schedule; without priorities every regular category has the same coefficients, but the
    tensors keep one entry per category ([1, 1, K'] per step, [T + 1, K'] tables), as the per-code schedule."""

    def __init__(self, num_codes: int, device):
        self.steps, self.regular, self.device = SCHEDULE["steps"], num_codes + 1, device
        t_count = self.steps

        def ramp(start, end, identity):
            return [identity] + [i / (t_count - 1) * (end - start) + start for i in range(t_count)]

        self.alpha_bar = ramp(SCHEDULE["alpha_bar_start"], SCHEDULE["alpha_bar_end"], 1.0)
        self.gamma_bar = ramp(SCHEDULE["gamma_bar_start"], SCHEDULE["gamma_bar_end"], 0.0)
        cum = [self.cumulative(t) for t in range(self.steps + 1)]
        one = [(1.0, 0.0, 0.0)] + [self.jump_values(t - 1, t) for t in range(1, self.steps + 1)]
        self.cum_tables = self._tables(cum)
        self.one_tables = self._tables(one)

    def cumulative(self, t: int):
        a, g = self.alpha_bar[t], self.gamma_bar[t]
        return a, (1.0 - a - g) / self.regular, g

    def jump_values(self, s: int, t: int):
        (ps, _, gs), (pt, _, gt) = self.cumulative(s), self.cumulative(t)
        alpha = min(max(pt / ps, 0.0), 1.0)
        gamma = min(max(1.0 - (1.0 - gt) / (1.0 - gs), 0.0), 1.0)
        beta = min(max((1.0 - alpha - gamma) / self.regular, 0.0), 1.0)
        return alpha, beta, gamma

    def _tables(self, rows):
        def table(f):
            v = torch.tensor([clamped_ln(f(r)) for r in rows], dtype=torch.float32)
            return v[:, None].expand(len(rows), self.regular).contiguous().to(self.device)

        return dict(alpha=table(lambda r: r[0]), beta=table(lambda r: r[1]), gamma=table(lambda r: r[2]),
                    keep=table(lambda r: r[0] + r[1]))

    def _coefficients(self, values):
        a, b, g = values
        full = lambda v: torch.full((1, 1, self.regular), clamped_ln(v), device=self.device)  # noqa: E731
        return dict(alpha=full(a), beta=full(b), gamma=full(g), keep=full(a + b))

    def jump(self, t: int, s: int):
        """(at_t, at_s, step) of the jump s → t, uploaded per call as LogSchedule::jump does."""
        return (self._coefficients(self.cumulative(t)), self._coefficients(self.cumulative(s)),
                self._coefficients(self.jump_values(s, t)))

    def transition(self, t: torch.Tensor):
        def rows(tables, index):
            return {k: v.index_select(0, index).unsqueeze(1) for k, v in tables.items()}

        return rows(self.cum_tables, t), rows(self.cum_tables, t - 1), rows(self.one_tables, t)

    def q_xt_given_x0(self, x0: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        b, n = x0.shape
        index = (t.reshape(b, 1) * self.regular + x0).reshape(-1)
        pick = lambda table: table.reshape(-1).index_select(0, index).reshape(b, n, 1)  # noqa: E731
        is_x0 = F.one_hot(x0, self.regular).bool()
        regular = torch.where(is_x0, pick(self.cum_tables["keep"]), pick(self.cum_tables["beta"]))
        return torch.cat([regular, pick(self.cum_tables["gamma"])], 2)

    def log_prior(self) -> torch.Tensor:
        g = self.gamma_bar[self.steps]
        values = [clamped_ln((1.0 - g) / self.regular)] * self.regular + [clamped_ln(g)]
        return torch.tensor(values, dtype=torch.float32, device=self.device).reshape(1, 1, -1)


def log_one_hot(ids: torch.Tensor, classes: int) -> torch.Tensor:
    out = torch.full((*ids.shape, classes), LOG_ZERO, device=ids.device)
    return out.scatter(2, ids.unsqueeze(2), 0.0)


def posterior(log_x0: torch.Tensor, x_t: torch.Tensor, tr) -> torch.Tensor:
    """p(x_s | x_t) = Σ_k q(x_s | x_t, x0 = k) p(x0 = k), O(K') per position, in log space (process.rs)."""
    at_t, at_s, step = tr
    regular = log_x0.shape[2]
    lse = lambda x: torch.logsumexp(x, 2, keepdim=True)  # noqa: E731
    is_mask = (x_t == regular).unsqueeze(2)
    is_i = torch.arange(regular, device=x_t.device).reshape(1, 1, -1) == x_t.unsqueeze(2)
    log_q = torch.where(is_mask, at_t["gamma"], torch.where(is_i, at_t["keep"], at_t["beta"]))
    log_w = log_x0.clamp_min(LOG_ZERO) - log_q
    log_w = log_w - lse(log_w)
    over_k = lambda c: lse(log_w + c + at_s["beta"])  # noqa: E731
    sum_alpha, sum_beta, sum_gamma = over_k(step["alpha"]), over_k(step["beta"]), over_k(step["gamma"])
    sum_mask = lse(log_w + at_s["gamma"])
    own = log_w + at_s["alpha"]
    regular_i = torch.logaddexp(
        own + torch.where(is_i, step["keep"], step["beta"]),
        torch.where(is_i, torch.logaddexp(sum_alpha, sum_beta), sum_beta),
    )
    mask_i = torch.logaddexp(own + step["gamma"], sum_gamma)
    regular_part = torch.where(is_mask, mask_i, regular_i)
    regular_total = lse(regular_part)
    normaliser = torch.where(is_mask, torch.logaddexp(regular_total, sum_mask), regular_total)
    mask_part = torch.where(is_mask, sum_mask - normaliser, torch.full_like(normaliser, LOG_ZERO))
    return torch.cat([regular_part - normaliser, mask_part], 2).clamp(LOG_ZERO, 0.0)


def sample_categorical(log_probs: torch.Tensor, uniforms: torch.Tensor) -> torch.Tensor:
    categories = log_probs.shape[2]
    relative = log_probs - log_probs.amax(2, keepdim=True)
    possible = relative >= NEGLIGIBLE_LOG_PROB
    probs = relative.exp().masked_fill(~possible, 0.0)
    cdf = probs.cumsum(2)
    threshold = uniforms.unsqueeze(2) * cdf[:, :, -1:]
    drawn = (cdf <= threshold).sum(2)
    ids = torch.arange(categories, device=log_probs.device).reshape(1, 1, -1)
    last_possible = torch.where(possible, ids, torch.zeros_like(ids)).amax(2)
    return torch.minimum(drawn, last_possible)


def diffusion_loss(schedule: Schedule, x0, x_t, t, log_x0_pred, aux_weight: float):
    tr = schedule.transition(t)
    truth = posterior(log_one_hot(x0, schedule.regular), x_t, tr)
    model = posterior(log_x0_pred, x_t, tr)
    kl = (truth.exp() * (truth - model)).sum(2, keepdim=True)
    x0_index = x0.unsqueeze(2)
    decoder_nll = -model.gather(2, x0_index)
    first = (t == 1).reshape(-1, 1, 1)
    terms = torch.where(first, decoder_nll, kl)
    vlb = terms.mean()
    weight = (2.0 - t.float() / schedule.steps).reshape(-1, 1, 1)
    aux = (-log_x0_pred.gather(2, x0_index) * weight).mean()
    return vlb + aux * aux_weight


def step_times(steps: int, s: int | None) -> list[int]:
    s = min(max(s or steps, 1), steps)
    times = [math.floor(steps * (s - i) / s + 0.5) for i in range(s + 1)]  # f64::round, halves away from 0
    return [t for j, t in enumerate(times) if j == 0 or t != times[j - 1]]


def sample(model: TextToTokens, schedule: Schedule, texts: list[str], steps: int, guidance: float, seed: int,
           dev: Device) -> list[list[int]]:
    """sample.rs with free lengths: the straightforward loop (a full denoiser forward per step)."""
    device = dev.device
    batch, n, k = len(texts), model.denoiser.max_tokens, model.denoiser.num_codes
    bias = torch.zeros(batch, n, k + 1)
    bias[:, 0, k] = LOG_ZERO  # [PAD] barred from the first position: at least one token
    bias = bias.to(device)
    tokens, padding, _ = model.text.encode(texts, device)
    guided = guidance != 1.0
    if guided:
        tokens, padding = torch.cat([tokens, tokens], 0), torch.cat([padding, padding], 0)
        drop = torch.tensor([False] * batch + [True] * batch, device=device)
    else:
        drop = torch.zeros(batch, dtype=torch.bool, device=device)
    gen = torch.Generator().manual_seed(seed)
    uniforms = lambda: torch.rand(batch, n, generator=gen).to(device)  # noqa: E731
    x = sample_categorical(schedule.log_prior().expand(batch, n, k + 2), uniforms())
    times = step_times(schedule.steps, steps)
    for t, s in zip(times, times[1:]):
        t_tensor = torch.full((batch,), t, dtype=torch.long, device=device)
        if guided:
            out = model.denoiser(torch.cat([x, x], 0), torch.cat([t_tensor, t_tensor], 0), tokens, padding, drop)
            cond, uncond = out[:batch], out[batch:]
            log_x0 = F.log_softmax(uncond + (cond - uncond) * guidance, 2)
        else:
            log_x0 = model.denoiser(x, t_tensor, tokens, padding, drop)
        log_x0 = F.log_softmax(log_x0 + bias, 2)
        if s == 0:
            log_next = torch.cat([log_x0, torch.full((batch, n, 1), LOG_ZERO, device=device)], 2)
        else:
            log_next = posterior(log_x0, x, schedule.jump(t, s))
        x = sample_categorical(log_next, uniforms())
    rows = x.tolist()
    return [row[: row.index(k)] if k in row else row for row in rows]


def synthetic_tokens(num_codes: int, items: int, max_tokens: int, seed: int):
    rng = np.random.default_rng(seed)
    shortest = min(10, max_tokens)
    out = []
    for i in range(items):
        length = int(rng.integers(shortest, max_tokens + 1))
        out.append((rng.integers(0, num_codes, size=length).tolist(), CAPTIONS[i % len(CAPTIONS)]))
    return out


def diffusion_train_step(args, codes: int, dev: Device) -> dict:
    p = DIFFUSION_PRESETS[args.preset]
    device = dev.device
    torch.manual_seed(args.seed)
    model = TextToTokens(args.preset, codes).to(device).train()
    schedule = Schedule(codes, device)
    n = model.denoiser.max_tokens
    data = synthetic_tokens(codes, max(args.train_batch, len(CAPTIONS)), n, args.seed)
    optim = torch.optim.Adam(model.parameters(), lr=p["lr"], betas=(0.9, 0.999), eps=1e-5, weight_decay=WEIGHT_DECAY)
    rng = np.random.default_rng(args.seed ^ 0xBE7C)
    times, last_loss = [], float("nan")
    for i in range(args.warmup + args.iters):
        # The batch is drawn before the timer starts (bench.rs: step_batch).
        indices = rng.integers(0, len(data), size=args.train_batch)
        ids = np.full((args.train_batch, n), codes, dtype=np.int64)
        for b, j in enumerate(indices):
            seq = data[j][0][:n]
            ids[b, : len(seq)] = seq
        captions = [data[j][1] for j in indices]
        x0 = torch.from_numpy(ids).to(device)
        t = torch.from_numpy(rng.integers(1, schedule.steps + 1, size=args.train_batch)).to(device)
        uniforms = torch.from_numpy(rng.random((args.train_batch, n), dtype=np.float32)).to(device)
        drop = torch.from_numpy(rng.random(args.train_batch) < TEXT_DROP).to(device)
        started = time.perf_counter()
        x_t = sample_categorical(schedule.q_xt_given_x0(x0, t), uniforms)
        tokens, padding, _ = model.text.encode(captions, device)
        log_x0 = model.denoiser(x_t, t, tokens, padding, drop)
        loss = diffusion_loss(schedule, x0, x_t, t, log_x0, AUX_WEIGHT)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        dev.sync()
        elapsed = time.perf_counter() - started
        if i >= args.warmup:
            times.append(elapsed)
        if i + 1 == args.warmup + args.iters:
            last_loss = float(loss.detach())
    tm = timing(times, "steps_per_s")
    return {
        "batch": args.train_batch, "tokens": n, "warmup": args.warmup,
        **{k: tm[k] for k in ("iters", "median_s", "mean_s", "min_s", "max_s", "steps_per_s")},
        "last_loss": last_loss,
    }


def bench_diffusion(args, dev: Device) -> dict:
    preset = "tiny" if args.preset == "tiny" else "paper"
    codes = args.codes or DIFFUSION_PRESETS[args.preset]["codes"]
    if not 1 <= args.steps <= SCHEDULE["steps"]:
        raise SystemExit(f"--steps {args.steps} is outside 1..={SCHEDULE['steps']}")
    params = TextToTokens(args.preset, codes).params()
    print(f"the {preset} diffusion model on torch {dev.device}: {codes} codes, {params['total']} parameters",
          file=sys.stderr)
    peaks = [peak_rss_mib()]
    sample_out = None
    if not args.no_sample:
        peak_reset = dev.reset_memory()
        torch.manual_seed(args.seed)
        model = TextToTokens(args.preset, codes).to(dev.device).eval()
        schedule = Schedule(codes, dev.device)
        texts = [CAPTIONS[i % len(CAPTIONS)] for i in range(args.batch)]
        times, mean_tokens = [], float("nan")
        with torch.inference_mode():
            for i in range(args.warmup + args.iters):
                started = time.perf_counter()
                sampled = sample(model, schedule, texts, args.steps, args.guidance, args.seed + i, dev)
                dev.sync()
                elapsed = time.perf_counter() - started
                if i >= args.warmup:
                    times.append(elapsed)
                mean_tokens = sum(len(s) for s in sampled) / len(sampled)
        per_call = timing(times, "calls_per_s")
        mem = dev.memory()
        peaks.append(mem["peak_rss_mib"])
        print(f"sample: median {per_call['median_s']:.4f} s per call", file=sys.stderr)
        sample_out = {
            "batch": args.batch, "steps": len(step_times(SCHEDULE["steps"], args.steps)) - 1,
            "guidance": args.guidance, "warmup": args.warmup, "iters": args.iters, "per_call": per_call,
            "per_motion": per_item(per_call, args.batch, "motions_per_s"), "mean_tokens": mean_tokens, **mem,
            "peak_rss_of_this_part_only": peak_reset,
        }
        del model
    train_out = None
    if not args.no_train:
        peak_reset = dev.reset_memory()
        train_out = diffusion_train_step(args, codes, dev)
        mem = dev.memory()
        peaks.append(mem["peak_rss_mib"])
        train_out.update(mem)
        train_out["peak_rss_of_this_part_only"] = peak_reset
        print(f"train step: median {train_out['median_s']:.4f} s", file=sys.stderr)
    known = [p for p in peaks if p is not None]
    return {
        "bench": "diffusion", "backend": f"torch-{dev.device.type}", "torch": torch.__version__,
        "threads": torch.get_num_threads(), "preset": preset, "codes": codes,
        "max_tokens": DIFFUSION_PRESETS[args.preset]["denoiser"]["max_tokens"], "diffusion_steps": SCHEDULE["steps"],
        "params": params, "sample": sample_out, "train_step": train_out, "peak_rss_mib": max(known) if known else None,
    }


def bench_params(args, dev: Device) -> dict:
    out = {"vq": {}, "diffusion": {}}
    for preset in ("tiny", "humanml3d"):
        out["vq"][preset] = num_params(VqVae(vq_config(preset)))
    for preset in ("tiny", "paper"):
        out["diffusion"][preset] = TextToTokens(preset, DIFFUSION_PRESETS[preset]["codes"]).params()
    return out


def main() -> int:
    global RSS_AFTER_IMPORT_MIB
    RSS_AFTER_IMPORT_MIB = peak_rss_mib()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (default 2)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    sub = parser.add_subparsers(dest="command", required=True)

    vq = sub.add_parser("vq", help="as `m2dm bench vq`")
    vq.add_argument("--preset", choices=["tiny", "humanml3d", "paper"], default="tiny")
    vq.add_argument("--batch", type=int, default=32)
    vq.add_argument("--frames", type=int, default=64)
    vq.add_argument("--iters", type=int, default=10)
    vq.add_argument("--warmup", type=int, default=2)
    vq.add_argument("--data", help="tokenise DIR/new_joint_vecs/*.npy [default: synthetic features]")
    vq.add_argument("--clips", type=int, default=200, help="synthetic items to tokenise (without --data)")
    vq.add_argument("--tokenize-batch", type=int, default=64)
    vq.add_argument("--no-tokenize", action="store_true")
    vq.add_argument("--seed", type=int, default=0)

    diff = sub.add_parser("diffusion", help="as `m2dm bench diffusion`")
    diff.add_argument("--preset", choices=["tiny", "paper", "humanml3d"], default="tiny")
    diff.add_argument("--codes", type=int)
    diff.add_argument("--batch", type=int, default=1)
    diff.add_argument("--steps", type=int, default=100)
    diff.add_argument("--guidance", type=float, default=1.0)
    diff.add_argument("--iters", type=int, default=5)
    diff.add_argument("--warmup", type=int, default=1)
    diff.add_argument("--train-batch", type=int, default=32)
    diff.add_argument("--no-train", action="store_true")
    diff.add_argument("--no-sample", action="store_true")
    diff.add_argument("--seed", type=int, default=0)

    sub.add_parser("params", help="parameter counts of every preset")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    dev = Device(args.device)
    if args.command in ("vq", "diffusion") and min(args.iters, args.batch) < 1:
        raise SystemExit("--iters and --batch must be at least 1")
    run = {"vq": bench_vq, "diffusion": bench_diffusion, "params": bench_params}[args.command]
    report = run(args, dev)
    report["rss_after_import_mib"] = RSS_AFTER_IMPORT_MIB
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
