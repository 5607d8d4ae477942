"""Text encoders: a built-in frozen hashed-word table (default) or a local T5 encoder.

Both map instructions to (B, text_len, text_dim) tokens with padded positions zeroed, the
contract of Wan's umT5 context. Nothing is ever downloaded: the T5 path loads from a local
directory only, and only safetensors weights.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor, nn

from agents.metis.config import MetisConfig


def tokenize(text: str, vocab: int, length: int) -> list[int]:
    """Word ids in ``1 .. vocab - 1`` (crc32 of each lower-cased word), truncated to ``length``."""
    words = re.findall(r"[a-z0-9]+", text.lower())
    return [zlib.crc32(w.encode()) % (vocab - 1) + 1 for w in words][:length]


class BuiltinTextEncoder(nn.Module):
    """A frozen random word-embedding table standing in for T5 at tiny scale.

    The table is a buffer (saved with the checkpoint, never trained) drawn from a fixed seed, so
    the same instruction always gives the same tokens.
    """

    def __init__(self, config: MetisConfig, seed: int = 0) -> None:
        super().__init__()
        self.length = config.text_len
        self.vocab = config.text_vocab
        shape = (config.text_vocab, config.text_dim)
        # meta tensors hold no values, and meta randn is a Python kernel that imports sympy and torch._dynamo
        meta = torch.get_default_device().type == "meta"
        generator = torch.Generator().manual_seed(seed)
        self.register_buffer("table", torch.empty(shape) if meta else torch.randn(shape, generator=generator))

    def forward(self, texts: Sequence[str]) -> Tensor:
        """(B, text_len, text_dim) tokens of the instructions, zeros where padded."""
        out = torch.zeros(len(texts), self.length, self.table.shape[1], dtype=self.table.dtype)
        for row, text in enumerate(texts):
            ids = tokenize(text, self.vocab, self.length)
            if ids:
                out[row, : len(ids)] = self.table[torch.tensor(ids)]
        return out


class T5TextEncoder:
    """A T5 (or umT5) encoder loaded from a local directory through ``transformers``.

    Args:
        path: Directory with the tokenizer and safetensors weights.
        length: Tokens kept (Wan uses 512; Fast-WAM truncates to 128).

    Raises:
        RuntimeError: ``transformers`` is not installed.
        FileNotFoundError: The directory does not exist (nothing is downloaded).
    """

    def __init__(self, path: str | Path, length: int) -> None:
        path = Path(path)
        if not path.is_dir():
            raise FileNotFoundError(
                f"T5 encoder directory {path} does not exist; metis-eval loads text encoders only from a "
                "local directory and never downloads weights"
            )
        try:
            import transformers
        except ImportError as err:
            raise RuntimeError("the T5 text encoder needs `transformers`: pip install 'metis-eval[t5]'") from err
        self.length = length
        self.tokenizer = transformers.AutoTokenizer.from_pretrained(path, local_files_only=True)
        self.model = transformers.T5EncoderModel.from_pretrained(path, local_files_only=True, use_safetensors=True)
        self.model.eval()
        self._cache: dict[str, Tensor] = {}

    def __call__(self, texts: Sequence[str]) -> Tensor:
        """(B, length, d_model) encoder states of the instructions (cached per string)."""
        return torch.stack([self._encode(t) for t in texts])

    @torch.no_grad()
    def _encode(self, text: str) -> Tensor:
        if text not in self._cache:
            batch = self.tokenizer(text, max_length=self.length, truncation=True, return_tensors="pt")
            hidden = self.model(**batch).last_hidden_state[0]
            out = torch.zeros(self.length, hidden.shape[-1])
            out[: hidden.shape[0]] = hidden  # padded positions stay zero, as Wan does
            self._cache[text] = out
        return self._cache[text]
