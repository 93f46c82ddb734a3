"""The ``tokenizers`` library behind the few calls gaussedit makes, the same on every release it supports.

Two generations of the library are in use:

* **0.15 - 0.23**: one ``tokenizers.Tokenizer`` is both edited (``enable_padding``, ``enable_truncation``,
  ``add_tokens``) and used (``encode``, ``encode_batch``, ``token_to_id``); encodings carry ``tokens`` and
  ``overflowing``.
* **1.x**: an editable ``Tokenizer`` (``padding`` / ``truncation`` attributes taking ``Padding`` /
  ``Truncation`` objects, ``add_tokens``) is turned by ``compile()`` into a ``CompiledTokenizer`` that encodes;
  ``pre_tokenizers.ByteLevel`` and ``processors.ByteLevel`` are gone (the BPE model has ``byte_level``), and
  encodings carry neither ``tokens`` nor ``overflowing``.

Both read the ``tokenizer.json`` document, and 1.x converts the older byte-level components when it reads one
(``ByteLevel`` pre-tokenizers become the BPE model's ``byte_level`` and its split): the same document gives the same
ids on 0.15, 0.23 and 1.0 (``tests/models/test_fast_tokenizer.py``). So gaussedit builds every tokenizer from such
a document (:mod:`gaussedit.models.tokenizer` writes CLIP's from ``vocab.json`` + ``merges.txt``) and reaches the
library only through :class:`FastTokenizer`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence


def compiles() -> bool:
    """Whether the installed ``tokenizers`` is the 1.x generation (an editable ``Tokenizer`` plus ``compile()``)."""
    from tokenizers import Tokenizer

    return callable(getattr(Tokenizer, "compile", None))


@dataclass
class Encoded:
    """One text's encoding.

    Attributes:
        ids: token ids (special tokens and padding included, as the tokenizer's settings make them).
        mask: 1 over the text's own and special tokens, 0 over padding (same length as ``ids``).
        truncated: whether the text had more tokens than the set length (its end was cut; the end token kept).
    """

    ids: list[int]
    mask: list[int]
    truncated: bool = False


class FastTokenizer:
    """A ``tokenizers`` tokenizer of either generation (see the module docstring).

    Args:
        tokenizer: the library's ``Tokenizer`` (read from a ``tokenizer.json`` document).
    """

    def __init__(self, tokenizer: Any) -> None:
        self._tokenizer = tokenizer
        self._compiles = compiles()
        self._compiled: Any = None
        self._length: int | None = None

    @classmethod
    def from_json(cls, document: str) -> "FastTokenizer":
        """Read a ``tokenizer.json`` document (a JSON string).

        Raises:
            ValueError: the library's own error for a malformed document (1.x reports a bad component here too,
                by compiling once).
        """
        from tokenizers import Tokenizer

        made = cls(Tokenizer.from_str(document))
        made._encoder()  # 1.x checks the components only when compiling
        return made

    @classmethod
    def from_file(cls, path: str | Path) -> "FastTokenizer":
        """Read a ``tokenizer.json`` file (see :meth:`from_json`; an unreadable file is a one-line ConfigError)."""
        from gaussedit.errors import ConfigError
        from gaussedit.text_files import read_text_file

        text = read_text_file(path, what="tokenizer file", error=ConfigError, fix="re-export the tokenizer")
        return cls.from_json(text)

    # ------------------------------------------------------------------ settings
    def set_length(self, max_length: int, pad_id: int, pad_token: str) -> None:
        """Truncate every encoding to ``max_length`` (keeping the end token) and pad it to that length."""
        tok = self._tokenizer
        if self._compiles:
            from tokenizers import Padding, Truncation

            tok.truncation = Truncation(max_length=max_length)
            tok.padding = Padding(length=max_length, pad_id=pad_id, pad_token=pad_token)
        else:
            tok.enable_truncation(max_length=max_length)
            tok.enable_padding(length=max_length, pad_id=pad_id, pad_token=pad_token)
        self._length, self._compiled = max_length, None

    def clear_length(self) -> None:
        """Neither truncate nor pad (the encodings have each text's own length)."""
        tok = self._tokenizer
        if self._compiles:
            tok.truncation = None
            tok.padding = None
        else:
            tok.no_truncation()
            tok.no_padding()
        self._length, self._compiled = None, None

    def add_token(self, token: str, *, special: bool = False) -> int:
        """Add ``token`` as one unsplittable piece (a whole word, matched in the text as written); returns its id.
        A token already in the vocabulary keeps its id."""
        from tokenizers import AddedToken

        existing = self.token_to_id(token)
        if existing is not None:
            return existing
        added = AddedToken(token, single_word=not special, normalized=False, special=special)
        (self._tokenizer.add_special_tokens if special else self._tokenizer.add_tokens)([added])
        self._compiled = None
        found = self.token_to_id(token)
        if found is None:  # cannot happen with either generation; a clear error if a release changes it
            raise RuntimeError(f"tokenizers did not add {token!r}")
        return found

    def copy(self) -> "FastTokenizer":
        """An independent copy (its settings and added tokens are its own)."""
        made = FastTokenizer(copy.deepcopy(self._tokenizer) if self._compiles else
                             self._tokenizer.__class__.from_str(self._tokenizer.to_str()))  # fmt: skip
        made._length = self._length
        return made

    def to_json(self) -> str:
        """The ``tokenizer.json`` document of the tokenizer as it is now."""
        return str(self._tokenizer.to_str())

    # ------------------------------------------------------------------ use
    def _encoder(self) -> Any:
        if not self._compiles:
            return self._tokenizer
        if self._compiled is None:
            self._compiled = self._tokenizer.compile()
        return self._compiled

    def token_to_id(self, token: str) -> int | None:
        found = self._encoder().token_to_id(token)
        return None if found is None else int(found)

    def id_to_token(self, index: int) -> str | None:
        return self._encoder().id_to_token(int(index))

    def vocab_size(self) -> int:
        """Ids run from 0 to this − 1 (added tokens included)."""
        return int(self._encoder().get_vocab_size(with_added_tokens=True))

    def encode(self, text: str, *, special_tokens: bool = True) -> Encoded:
        """One text (``special_tokens``: with the start and end tokens the post-processor adds)."""
        return self.encode_batch([text], special_tokens=special_tokens)[0]

    def encode_batch(self, texts: Sequence[str], *, special_tokens: bool = True) -> list[Encoded]:
        """Each text's :class:`Encoded`, in order."""
        encodings = self._encoder().encode_batch(list(texts), add_special_tokens=special_tokens)
        out = []
        for text, e in zip(texts, encodings):
            ids, mask = [int(i) for i in e.ids], [int(m) for m in e.attention_mask]
            if hasattr(e, "overflowing"):
                truncated = bool(e.overflowing)
            else:  # 1.x: a full sequence may be a cut one; count the text's tokens without the length setting
                truncated = self._length is not None and all(mask) and self._untruncated_count(text, special_tokens) > len(ids)
            out.append(Encoded(ids, mask, truncated))
        return out

    def _untruncated_count(self, text: str, special_tokens: bool) -> int:
        free = self.copy()
        free.clear_length()
        return len(free.encode(text, special_tokens=special_tokens).ids)

    def tokens(self, text: str) -> list[str]:
        """The token strings of one text (special tokens and padding included)."""
        encoder = self._encoder()
        if self._compiles:
            return [str(t) for t in encoder.tokenize(text)]
        return list(encoder.encode(text).tokens)
