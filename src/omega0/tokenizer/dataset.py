"""Action chunks from an ω-HOME dataset, and fitting/evaluating the FAST tokenizer on them.

Chunks are cut the way `OmegaDataset` cuts them for training: a window of H actions
starting at frame t; past the episode end the last action is repeated. They are
normalized with the dataset's `NormStats` before tokenizing, and the stats travel with
the tokenizer (`norm_stats.json` beside it, its fingerprint in config.json), so that the
tokens the VLM learns are those of the same normalized actions the policy sees.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

from omega0.data import NormStats, OmegaDataset
from omega0.data.keys import ACTION
from omega0.tokenizer.fast import FastTokenizer, FastTokenizerConfig

logger = logging.getLogger(__name__)

NORM_STATS_FILE = "norm_stats.json"


def action_chunks(actions: np.ndarray, horizon: int, stride: int = 1) -> np.ndarray:
    """Windows of `horizon` actions starting every `stride` frames: (T, D) -> (N, H, D).

    Past the end of the episode the last action is repeated (as the dataset pads).
    """
    actions = np.asarray(actions)
    if actions.ndim != 2 or actions.shape[0] == 0:
        raise ValueError(f"action_chunks: expected actions (T>0, D), got {actions.shape}")
    if horizon < 1 or stride < 1:
        raise ValueError(f"action_chunks: horizon and stride must be >= 1, got {horizon}, {stride}")
    t = actions.shape[0]
    starts = np.arange(0, t, stride)
    idx = np.minimum(starts[:, None] + np.arange(horizon)[None, :], t - 1)  # (N, H)
    return actions[idx]  # (N, H, D)


def dataset_chunks(
    root: str | os.PathLike,
    horizon: int = 25,
    norm_stats=None,
    stride: int = 1,
    max_chunks: int | None = None,
    episodes: list[int] | None = None,
    seed: int = 0,
):
    """Normalized action chunks (N, H, 66) of a dataset, and the NormStats used.

    norm_stats: a `NormStats` (default: `NormStats.from_dataset(root)`). `episodes`
    restricts to those episode indices; `max_chunks` keeps a seeded random subset.
    """
    root = Path(root)
    ds = OmegaDataset(root, horizon=horizon, load_future=False)
    if norm_stats is None:
        norm_stats = NormStats.from_dataset(root)
    wanted = range(ds.meta.num_episodes) if episodes is None else episodes
    out = []
    for ep in wanted:
        actions = ds.read_episode(ep, keys=[ACTION])[ACTION]
        if actions.ndim != 2:
            raise ValueError(f"{root}: episode {ep} has '{ACTION}' of shape {actions.shape}, expected (T, D)")
        out.append(action_chunks(norm_stats.normalize_action(np.asarray(actions, np.float32)), horizon, stride))
    if not out:
        raise ValueError(f"{root}: no episodes to read action chunks from")
    chunks = np.concatenate(out).astype(np.float32)
    if max_chunks is not None and chunks.shape[0] > max_chunks:
        keep = np.sort(np.random.default_rng(seed).choice(chunks.shape[0], size=max_chunks, replace=False))
        chunks = chunks[keep]
    return chunks, norm_stats


def fit_from_dataset(
    root: str | os.PathLike | list,
    horizon: int = 25,
    scale: float = 10.0,
    vocab_size: int = 1024,
    norm_stats=None,
    stride: int = 1,
    max_chunks: int | None = 50_000,
    seed: int = 0,
) -> tuple[FastTokenizer, object]:
    """Fit a FAST tokenizer on normalized action chunks -> (tokenizer, NormStats).

    root: one dataset or a list (a training mixture). Default stats: the dataset's own, or
    `NormStats.merge` of every dataset's for a list; `max_chunks` bounds the total.
    """
    roots = list(root) if isinstance(root, (list, tuple)) else [root]
    if not roots:
        raise ValueError("fit_from_dataset: no dataset given")
    if norm_stats is None:
        per = [NormStats.from_dataset(r) for r in roots]
        norm_stats = per[0] if len(per) == 1 else NormStats.merge(per)
    share = None if max_chunks is None else max(1, max_chunks // len(roots))
    chunks = np.concatenate([dataset_chunks(r, horizon, norm_stats, stride, share, seed=seed)[0] for r in roots])
    config = FastTokenizerConfig(horizon=horizon, action_dim=chunks.shape[-1], scale=scale, vocab_size=vocab_size)
    tok = FastTokenizer.fit(
        chunks, config, norm_stats_fingerprint=norm_stats.fingerprint(),
        embodiment=getattr(norm_stats, "embodiment", None)
    )
    return tok, norm_stats


def save_with_stats(tokenizer: FastTokenizer, directory: str | os.PathLike, norm_stats=None) -> Path:
    """Save the tokenizer and (if given) the NormStats it was fitted under, in one directory."""
    d = tokenizer.save(directory)
    if norm_stats is not None:
        if norm_stats.fingerprint() != tokenizer.norm_stats_fingerprint:
            raise ValueError("save_with_stats: the NormStats given are not the ones the tokenizer was fitted under")
        norm_stats.save(d / NORM_STATS_FILE)
    return d


def load_stats(directory: str | os.PathLike, tokenizer: FastTokenizer):
    """The NormStats saved beside a tokenizer, checked against its fingerprint; None if absent."""
    path = Path(directory) / NORM_STATS_FILE
    if not path.is_file():
        return None

    stats = NormStats.load(path)
    if tokenizer.norm_stats_fingerprint is not None and stats.fingerprint() != tokenizer.norm_stats_fingerprint:
        raise ValueError(
            f"{path}: fingerprint {stats.fingerprint()[:12]} does not match the tokenizer's "
            f"{tokenizer.norm_stats_fingerprint[:12]} (config.json)"
        )
    return stats


def evaluate(tokenizer: FastTokenizer, chunks: np.ndarray, batch_size: int = 1024) -> dict:
    """Tokens per chunk, L_tok (mean L1, normalized units), malformed count and chunks/s.

    chunks/s counts encode + decode together, timed over the whole set.
    """
    chunks = np.asarray(chunks, dtype=np.float32)
    n = chunks.shape[0]
    if n == 0:
        raise ValueError("evaluate: no chunks")
    lengths, abs_err, malformed = [], 0.0, 0
    t0 = time.perf_counter()
    for i in range(0, n, batch_size):
        batch = chunks[i : i + batch_size]
        ids = tokenizer.encode(batch)
        rec, bad = tokenizer.decode(ids)
        lengths.extend(len(x) for x in ids)
        abs_err += float(np.abs(rec - batch).sum())
        malformed += int(bad.sum())
    elapsed = time.perf_counter() - t0
    return {
        "num_chunks": int(n),
        "tokens_per_chunk": float(np.mean(lengths)),
        "max_tokens_per_chunk": int(np.max(lengths)),
        "raw_values_per_chunk": tokenizer.config.num_values,
        "l1": abs_err / chunks.size,
        "malformed": malformed,
        "chunks_per_s": n / elapsed if elapsed > 0 else float("inf"),
    }
