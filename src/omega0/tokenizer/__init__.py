"""The whole-body FAST tokenizer (paper §Stage 1): DCT + rounding + BPE over action chunks."""

from omega0.tokenizer.dataset import action_chunks, dataset_chunks, evaluate, fit_from_dataset
from omega0.tokenizer.fast import (
    TOKENIZER_PRESETS,
    FastTokenizer,
    FastTokenizerConfig,
    dct_matrix,
    get_tokenizer_config,
)

__all__ = [
    "TOKENIZER_PRESETS",
    "FastTokenizer",
    "FastTokenizerConfig",
    "action_chunks",
    "dataset_chunks",
    "dct_matrix",
    "evaluate",
    "fit_from_dataset",
    "get_tokenizer_config",
]
