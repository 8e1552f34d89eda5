"""The whole-body FAST tokenizer: DCT + scalar quantization + BPE over action chunks.

Encoding a NORMALIZED chunk a (H, 66) (after `NormStats.normalize_action`):

    C = DCT(a)                      # (H, 66) orthonormal DCT-II along time, per dimension
    Q = round(C * scale)            # integers; smooth chunks leave most high frequencies 0
    q = Q.reshape(H * 66)           # lowest frequency first, dimensions interleaved:
                                    #   [f0 d0, f0 d1, ..., f0 d65, f1 d0, ...]
    s = symbols(q)                  # one unicode character per integer
    ids = BPE(s)                    # compressed into ids in [0, vocab_size)

Decoding inverts each step. BPE is lossless, so the only loss is the rounding, and the
orthonormal DCT keeps its energy: this is the paper's L_tok (L1 reconstruction).

Choices beyond Pertsch et al. (FAST), said here so they can be judged:
- The symbol string is pre-split into one "word" per frequency row (66 symbols): BPE
  merges never span two rows. That lets the BPE word cache serve the many repeated
  rows (an all-zero high-frequency row is one cached word), which about doubles encode
  speed for a few percent more tokens.
- Integers are clipped to the range seen at fit time (every value in it is in the
  alphabet, seen or not); values outside decode to the nearest end of the range.
- Decoding never raises: a truncated, over-long or out-of-vocabulary sequence returns a
  chunk of the right shape (missing coefficients are 0, i.e. the truncated high
  frequencies) and `malformed=True`.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from omega0.embodiment import ACTION_DIM
from omega0.fileio import atomic_write_json, atomic_write_text
from omega0.registry import lookup

logger = logging.getLogger(__name__)

CONFIG_FILE = "config.json"
BPE_FILE = "tokenizer.json"
FORMAT_NAME = "omega0.fast_tokenizer"
FORMAT_VERSION = 1

# Symbols: integer v maps to chr(_SYMBOL_BASE + v - min_value); _ROW_SEP separates frequency
# rows. Both lie outside ASCII whitespace/control characters and below the surrogate range.
_SYMBOL_BASE = 0x100
_ROW_SEP = chr(0xFF)
_MAX_ALPHABET = 0xD800 - _SYMBOL_BASE


@dataclass(frozen=True)
class FastTokenizerConfig:
    """What the tokenizer is fitted with. `action_dim` always comes from the embodiment."""

    horizon: int = 25
    action_dim: int = ACTION_DIM
    scale: float = 10.0
    vocab_size: int = 1024

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"FastTokenizerConfig.horizon must be >= 1, got {self.horizon}")
        if self.action_dim < 1:
            raise ValueError(f"FastTokenizerConfig.action_dim must be >= 1, got {self.action_dim}")
        if not self.scale > 0:
            raise ValueError(f"FastTokenizerConfig.scale must be > 0, got {self.scale}")
        if self.vocab_size < 2:
            raise ValueError(f"FastTokenizerConfig.vocab_size must be >= 2, got {self.vocab_size}")

    @property
    def num_values(self) -> int:
        """Integers per chunk (H * action_dim), the most tokens a chunk can take."""
        return self.horizon * self.action_dim


TOKENIZER_PRESETS: dict[str, FastTokenizerConfig] = {
    "tiny": FastTokenizerConfig(horizon=8, vocab_size=256),
    "sim": FastTokenizerConfig(horizon=25, vocab_size=1024),
    "full": FastTokenizerConfig(horizon=25, vocab_size=1024),
}


def get_tokenizer_config(name: str) -> FastTokenizerConfig:
    """A preset by name ("tiny", "sim", "full"); a close miss suggests the intended name."""
    return lookup(TOKENIZER_PRESETS, name, "tokenizer preset")


def dct_matrix(n: int) -> np.ndarray:
    """Orthonormal DCT-II matrix (n, n): `coeffs = M @ x` equals scipy's dct(x, norm="ortho")."""
    k = np.arange(n)[:, None]
    t = np.arange(n)[None, :]
    m = np.cos(np.pi * (2 * t + 1) * k / (2 * n)) * np.sqrt(2.0 / n)
    m[0] /= np.sqrt(2.0)
    return m


def quantized_range(chunks: np.ndarray, config: FastTokenizerConfig) -> tuple[int, int]:
    """(min, max) of the rounded scaled DCT coefficients of chunks: the alphabet `fit` would use."""
    q = _quantize(_as_batch(chunks, config, "quantized_range"), dct_matrix(config.horizon), config.scale)
    return int(q.min()), int(q.max())


class FastTokenizer:
    """Whole-body FAST: `encode` (B, H, 66) normalized chunks -> token ids; `decode` back.

    Build with `FastTokenizer.fit(chunks, config)` or `FastTokenizer.load(dir)`.
    """

    def __init__(
        self,
        config: FastTokenizerConfig,
        bpe,  # tokenizers.Tokenizer
        min_value: int,
        max_value: int,
        norm_stats_fingerprint: str | None = None,
        embodiment: str | None = None,
        num_fit_chunks: int = 0,
    ) -> None:
        if max_value < min_value:
            raise ValueError(f"max_value {max_value} < min_value {min_value}")
        self.config = config
        self.min_value = int(min_value)
        self.max_value = int(max_value)
        self.norm_stats_fingerprint = norm_stats_fingerprint
        self.embodiment = embodiment
        self.num_fit_chunks = int(num_fit_chunks)
        self._bpe = bpe
        self._dct = dct_matrix(config.horizon)  # (H, H)
        self._vocab_size = bpe.get_vocab_size()
        # id -> symbol string, for a decode that is one join + one buffer read.
        table = [""] * self._vocab_size
        for piece, idx in bpe.get_vocab().items():
            table[idx] = piece
        self._pieces = table

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(
        cls,
        chunks: np.ndarray,
        config: FastTokenizerConfig | None = None,
        norm_stats_fingerprint: str | None = None,
        embodiment: str | None = None,
    ) -> FastTokenizer:
        """Fit the integer range and the BPE merges on normalized chunks (N, H, D).

        Deterministic: the same chunks and config give the same tokenizer.json.
        """
        from tokenizers import Tokenizer, models, pre_tokenizers, trainers  # lazy: only where text is tokenized

        config = config or FastTokenizerConfig()
        chunks = _as_batch(chunks, config, "fit")
        if chunks.shape[0] == 0:
            raise ValueError("FastTokenizer.fit needs at least one chunk, got 0")
        q = _quantize(chunks, dct_matrix(config.horizon), config.scale)  # (N, H, D) int64
        lo, hi = int(q.min()), int(q.max())
        alphabet_size = hi - lo + 1
        if alphabet_size > min(config.vocab_size, _MAX_ALPHABET):
            raise ValueError(
                f"the quantized coefficients span {alphabet_size} integers ({lo}..{hi}) at scale "
                f"{config.scale}, more than vocab_size={config.vocab_size}: raise vocab_size, lower the "
                "scale, or check that the chunks are normalized"
            )
        bpe = Tokenizer(models.BPE())
        bpe.pre_tokenizer = pre_tokenizers.Split(_ROW_SEP, behavior="removed")
        trainer = trainers.BpeTrainer(
            vocab_size=config.vocab_size,
            initial_alphabet=[chr(_SYMBOL_BASE + i) for i in range(alphabet_size)],
            limit_alphabet=alphabet_size,
            special_tokens=[],
            show_progress=False,
        )
        texts = _to_text(q, lo, hi)
        logger.info("fitting FAST BPE on %d chunks (alphabet %d, vocab %d)", len(texts), alphabet_size,
                    config.vocab_size)
        bpe.train_from_iterator(texts, trainer=trainer, length=len(texts))
        return cls(config, bpe, lo, hi, norm_stats_fingerprint, embodiment, num_fit_chunks=len(texts))

    # ------------------------------------------------------------------ coding
    @property
    def vocab_size(self) -> int:
        """Number of token ids (<= config.vocab_size; fewer when the data offers fewer merges)."""
        return self._vocab_size

    def encode(self, chunks: np.ndarray) -> list[list[int]] | list[int]:
        """Token ids of normalized chunks: (B, H, D) -> list of B id lists; (H, D) -> one list."""
        single = np.ndim(chunks) == 2
        batch = _as_batch(chunks, self.config, "encode")
        q = _quantize(batch, self._dct, self.config.scale)
        texts = _to_text(q, self.min_value, self.max_value)
        # encode_batch_fast skips the character offsets we never use (about 1.6x faster).
        encode = getattr(self._bpe, "encode_batch_fast", self._bpe.encode_batch)
        encodings = encode(texts, add_special_tokens=False)
        ids = [e.ids for e in encodings]
        return ids[0] if single else ids

    def decode(self, tokens: Sequence[Sequence[int]] | Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Chunks from token ids. Never raises on bad ids.

        tokens: a list of id sequences (-> chunks (B, H, D) float32, malformed (B,) bool) or one
        id sequence (-> chunk (H, D), malformed bool). A sequence is malformed when it holds
        ids outside [0, vocab_size) (dropped) or does not decode to exactly H * D integers
        (missing trailing coefficients are 0, extra ones are cut).
        """
        single = _is_single_sequence(tokens)
        seqs = [tokens] if single else list(tokens)
        n = self.config.num_values
        q = np.zeros((len(seqs), n), dtype=np.float64)  # (B, H*D)
        malformed = np.zeros(len(seqs), dtype=bool)
        for b, seq in enumerate(seqs):
            values, bad = self._ids_to_values(seq)
            if bad or values.shape[0] != n:
                malformed[b] = True
            m = min(n, values.shape[0])
            q[b, :m] = values[:m]
        coeffs = q.reshape(len(seqs), self.config.horizon, self.config.action_dim) / self.config.scale  # (B, H, D)
        chunks = np.einsum("kh,bkd->bhd", self._dct, coeffs).astype(np.float32)  # inverse = transpose
        if single:
            return chunks[0], bool(malformed[0])
        return chunks, malformed

    def _ids_to_values(self, seq) -> tuple[np.ndarray, bool]:
        try:
            ids = np.asarray(seq, dtype=np.int64).reshape(-1)
        except (TypeError, ValueError, OverflowError):
            return np.zeros(0), True
        ok = (ids >= 0) & (ids < self._vocab_size)
        bad = not bool(ok.all())
        if bad:
            ids = ids[ok]
        text = "".join([self._pieces[i] for i in ids.tolist()])
        codes = np.frombuffer(text.encode("utf-32-le"), dtype=np.uint32).astype(np.int64)
        return codes - _SYMBOL_BASE + self.min_value, bad

    def reconstruct(self, chunks: np.ndarray) -> np.ndarray:
        """decode(encode(chunks)) for (B, H, D) normalized chunks."""
        return self.decode(self.encode(np.asarray(chunks).reshape(-1, *np.shape(chunks)[-2:])))[0]

    def l1(self, chunks: np.ndarray) -> float:
        """The paper's L_tok: mean |decode(encode(a)) - a| over chunks (normalized units)."""
        batch = _as_batch(chunks, self.config, "l1")
        return float(np.abs(self.reconstruct(batch) - batch).mean())

    # ------------------------------------------------------------------ files
    def save(self, directory: str | os.PathLike) -> Path:
        """Write config.json and tokenizer.json into `directory` (each file atomically)."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        meta = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "config": asdict(self.config),
            "min_value": self.min_value,
            "max_value": self.max_value,
            "norm_stats_fingerprint": self.norm_stats_fingerprint,
            "embodiment": self.embodiment,
            "num_fit_chunks": self.num_fit_chunks,
            "vocab_size": self.vocab_size,
        }
        atomic_write_text(d / BPE_FILE, self._bpe.to_str())
        atomic_write_json(d / CONFIG_FILE, meta, indent=2, sort_keys=True)
        return d

    @classmethod
    def load(cls, directory: str | os.PathLike) -> FastTokenizer:
        """Load a directory written by `save`; a missing or mismatched part is a clear error."""
        from tokenizers import Tokenizer  # lazy: only where text is tokenized

        d = Path(directory)
        for name in (CONFIG_FILE, BPE_FILE):
            if not (d / name).is_file():
                raise FileNotFoundError(f"FAST tokenizer directory {d} has no {name}")
        try:
            meta = json.loads((d / CONFIG_FILE).read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{d / CONFIG_FILE} is not valid JSON: {exc}") from exc
        if meta.get("format") != FORMAT_NAME:
            raise ValueError(f"{d / CONFIG_FILE} is not a FAST tokenizer config (format={meta.get('format')!r})")
        if meta.get("version") != FORMAT_VERSION:
            raise ValueError(f"{d / CONFIG_FILE}: unsupported version {meta.get('version')!r} (expected "
                             f"{FORMAT_VERSION})")
        known = {f.name for f in fields(FastTokenizerConfig)}
        unknown = set(meta["config"]) - known
        if unknown:
            raise ValueError(f"{d / CONFIG_FILE}: unknown config fields {sorted(unknown)}")
        config = FastTokenizerConfig(**meta["config"])
        try:
            bpe = Tokenizer.from_file(str(d / BPE_FILE))
        except Exception as exc:  # tokenizers raises a bare Exception on a bad file
            raise ValueError(f"{d / BPE_FILE} could not be read: {exc}") from exc
        tok = cls(
            config,
            bpe,
            meta["min_value"],
            meta["max_value"],
            meta.get("norm_stats_fingerprint"),
            meta.get("embodiment"),
            meta.get("num_fit_chunks", 0),
        )
        if tok.vocab_size != meta.get("vocab_size", tok.vocab_size):
            raise ValueError(f"{d}: tokenizer.json has {tok.vocab_size} ids, config.json says {meta['vocab_size']}")
        return tok

    def __repr__(self) -> str:
        c = self.config
        return (
            f"FastTokenizer(horizon={c.horizon}, action_dim={c.action_dim}, scale={c.scale}, "
            f"vocab={self.vocab_size}, range=[{self.min_value}, {self.max_value}])"
        )


# ---------------------------------------------------------------------- helpers
def _as_batch(chunks, config: FastTokenizerConfig, what: str) -> np.ndarray:
    a = np.asarray(chunks, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    expected = (config.horizon, config.action_dim)
    if a.ndim != 3 or a.shape[1:] != expected:
        raise ValueError(f"FastTokenizer.{what}: expected chunks of shape (B, {expected[0]}, {expected[1]}), got "
                         f"{np.shape(chunks)}")
    if not np.isfinite(a).all():
        raise ValueError(f"FastTokenizer.{what}: chunks contain NaN or inf")
    return a


def _quantize(chunks: np.ndarray, dct: np.ndarray, scale: float) -> np.ndarray:
    coeffs = np.einsum("kh,bhd->bkd", dct, chunks)  # (B, H freq, D)
    return np.rint(coeffs * scale).astype(np.int64)


def _to_text(q: np.ndarray, lo: int, hi: int) -> list[str]:
    """(B, H, D) integers -> B strings: one symbol per integer, rows split by _ROW_SEP."""
    b, h, d = q.shape
    codes = np.empty((b, h, d + 1), dtype=np.uint32)  # (B, H, D + separator)
    codes[..., :d] = np.clip(q, lo, hi) - lo + _SYMBOL_BASE
    codes[..., d] = ord(_ROW_SEP)
    per_chunk = h * (d + 1)
    text = codes.tobytes().decode("utf-32-le")
    return [text[i * per_chunk : (i + 1) * per_chunk - 1] for i in range(b)]  # drop the final separator


def _is_single_sequence(tokens) -> bool:
    if isinstance(tokens, np.ndarray):
        return tokens.ndim == 1
    if hasattr(tokens, "dim") and callable(tokens.dim):  # a torch tensor
        return tokens.dim() == 1
    try:
        if len(tokens) == 0:
            return True
        first = tokens[0]
    except TypeError:
        return True
    return np.ndim(first) == 0
