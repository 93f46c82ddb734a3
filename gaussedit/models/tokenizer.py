"""CLIP's byte-level BPE tokenizer, read from the files every Stable Diffusion export ships, run by ``tokenizers``.

A diffusers or optimum export holds ``tokenizer/vocab.json`` + ``tokenizer/merges.txt`` (the slow-tokenizer
files), usually with ``tokenizer_config.json`` and ``special_tokens_map.json``, and sometimes a ready
``tokenizer.json`` (the fast tokenizer). :func:`load_clip_tokenizer` builds the same pipeline as transformers'
``CLIPTokenizerFast``: NFC, whitespace runs to one space, lower case; CLIP's split pattern then byte-level
pre-tokenization; BPE with the ``</w>`` end-of-word suffix; ``<|startoftext|> ... <|endoftext|>`` around the
pieces. Every sequence is truncated (keeping the end token) and padded to the encoder's length with the pad token
named in the tokenizer's own config files (``<|endoftext|>`` for SD 1.x, ``!`` for SD 2.x / OpenCLIP).

Token ids come back as an int64 tensor (B, max_length); models cast them to what their encoder takes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.models.fast_tokenizer import FastTokenizer
from gaussedit.models.files import read_json_object
from gaussedit.text_files import read_text_file

logger = logging.getLogger(__name__)

CLIP_SPLIT_PATTERN = r"""'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+"""
"""CLIP's pre-tokenization pattern (words, single digits, runs of other symbols, English contractions)."""

DEFAULT_SPECIAL = {
    "bos_token": "<|startoftext|>",
    "eos_token": "<|endoftext|>",
    "unk_token": "<|endoftext|>",
    "pad_token": "<|endoftext|>",
}
"""CLIP's special tokens when the config files do not name them (SD 1.x's tokenizer)."""


def bytes_to_unicode() -> dict[int, str]:
    """GPT-2/CLIP's reversible byte -> printable character table (the byte-level BPE's 256-symbol alphabet)."""
    printable = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1))
    printable += list(range(ord("®"), ord("ÿ") + 1))
    chars = printable[:]
    extra = 0
    for b in range(256):
        if b not in printable:
            printable.append(b)
            chars.append(256 + extra)
            extra += 1
    return dict(zip(printable, (chr(c) for c in chars)))


def clip_vocab_from_merges(merges: list[tuple[str, str]]) -> dict[str, int]:
    """CLIP's vocabulary as its own ``SimpleTokenizer`` builds it from the merges: the 256 byte symbols, the same
    with ``</w>``, one token per merge (in merge order), then ``<|startoftext|>`` and ``<|endoftext|>``."""
    symbols = list(bytes_to_unicode().values())
    tokens = symbols + [s + "</w>" for s in symbols] + [a + b for a, b in merges]
    tokens += ["<|startoftext|>", "<|endoftext|>"]
    return {t: i for i, t in enumerate(tokens)}


def write_clip_tokenizer_files(
    folder: str | Path,
    vocab: dict[str, int],
    merges: list[tuple[str, str]],
    *,
    max_length: int = 77,
    pad_token: str = "<|endoftext|>",
) -> Path:
    """Write ``vocab.json``, ``merges.txt``, ``tokenizer_config.json`` and ``special_tokens_map.json`` in the
    layout of a diffusers/transformers ``CLIPTokenizer`` folder. ``pad_token`` "<|endoftext|>" is SD 1.x's
    choice, "!" SD 2.x's. Returns the folder."""
    import json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "vocab.json").write_text(json.dumps(vocab, ensure_ascii=False), encoding="utf-8")
    (folder / "merges.txt").write_text("#version: 0.2\n" + "".join(f"{a} {b}\n" for a, b in merges), encoding="utf-8")
    special = {
        "bos_token": {"content": "<|startoftext|>", "lstrip": False, "normalized": True},
        "eos_token": {"content": "<|endoftext|>", "lstrip": False, "normalized": True},
        "unk_token": {"content": "<|endoftext|>", "lstrip": False, "normalized": True},
        "pad_token": pad_token,
    }
    (folder / "special_tokens_map.json").write_text(json.dumps(special), encoding="utf-8")
    config = {"model_max_length": max_length, "do_lower_case": True, "tokenizer_class": "CLIPTokenizer", **special}
    (folder / "tokenizer_config.json").write_text(json.dumps(config), encoding="utf-8")
    return folder


def _token_text(value: Any) -> str | None:
    """A special token as the config files write it: a string or ``{"content": ...}`` (an AddedToken)."""
    if isinstance(value, dict):
        value = value.get("content")
    return value if isinstance(value, str) else None


@dataclass
class ClipTokenizer:
    """A ready CLIP tokenizer: text -> (B, max_length) int64 ids.

    Attributes:
        tokenizer: the :class:`~gaussedit.models.fast_tokenizer.FastTokenizer` (truncation and padding set).
        max_length: sequence length of every encoding (77 for SD).
        pad_token, bos_token, eos_token: the special tokens; ``pad_id`` etc. are their ids.
        folder: where the files came from.
    """

    tokenizer: FastTokenizer
    max_length: int
    pad_token: str
    bos_token: str
    eos_token: str
    folder: Path | None = None

    @property
    def pad_id(self) -> int:
        return int(self.tokenizer.token_to_id(self.pad_token))

    @property
    def eos_id(self) -> int:
        return int(self.tokenizer.token_to_id(self.eos_token))

    @property
    def bos_id(self) -> int:
        return int(self.tokenizer.token_to_id(self.bos_token))

    @property
    def vocab_size(self) -> int:
        """Ids run from 0 to vocab_size − 1 (added tokens included)."""
        return self.tokenizer.vocab_size()

    def __call__(self, texts: list[str]) -> Tensor:
        """(B, max_length) int64 token ids, start token first, end token kept under truncation, then padding."""
        encodings = self.tokenizer.encode_batch(list(texts))
        return torch.tensor([e.ids for e in encodings], dtype=torch.int64).reshape(len(texts), self.max_length)

    def tokens(self, text: str) -> list[str]:
        """The token strings of one text, special tokens and padding included (for debugging and tests)."""
        return self.tokenizer.tokens(text)

    def with_max_length(self, max_length: int) -> "ClipTokenizer":
        """The same tokenizer padding/truncating to another length (an encoder with a static sequence axis)."""
        return configure_length(self.tokenizer.copy(), max_length, self)

    def copy(self) -> "ClipTokenizer":
        """An independent copy (adding a token to it leaves this one unchanged)."""
        return self.with_max_length(self.max_length)

    def content_ids(self, text: str) -> list[int]:
        """The ids of ``text``'s own pieces: no start, end or padding tokens."""
        special = {self.bos_id, self.eos_id, self.pad_id}
        return [i for i in self.tokenizer.encode(text).ids if i not in special]

    def add_token(self, token: str) -> int:
        """Add ``token`` as one unsplittable token (a concept token such as ``<v1>``); return its id."""
        return self.tokenizer.add_token(token)


def configure_length(tok: FastTokenizer, max_length: int, like: "ClipTokenizer") -> ClipTokenizer:
    """``tok`` truncated and padded to ``max_length`` with the special tokens of ``like``."""
    pad_id = tok.token_to_id(like.pad_token)
    if pad_id is None:
        raise ConfigError(f"the pad token {like.pad_token!r} is not in the vocabulary; fix the tokenizer's config files")
    tok.set_length(max_length, pad_id, like.pad_token)
    return ClipTokenizer(tok, max_length, like.pad_token, like.bos_token, like.eos_token, like.folder)


def clip_tokenizer_document(vocab: dict[str, int], merges: list[tuple[str, str]], special: dict[str, str]) -> dict:
    """The ``tokenizer.json`` document of CLIP's pipeline (as transformers' ``CLIPTokenizerFast`` builds it): NFC,
    whitespace runs to one space, lower case; CLIP's split pattern, then byte-level pieces; BPE with ``</w>``;
    ``bos ... eos`` around each text; the special tokens as added tokens. Every ``tokenizers`` release gaussedit
    supports reads it (:mod:`gaussedit.models.fast_tokenizer`); merges are written as ``"a b"`` strings, the form
    they all read.

    Raises:
        ConfigError: the start or end token is not in ``vocab``.
    """
    bos, eos = special["bos_token"], special["eos_token"]
    for token in (bos, eos):
        if token not in vocab:
            raise ConfigError(f"the tokenizer vocabulary has no {token!r}; re-export the tokenizer files")
    specials = [t for t in dict.fromkeys(special.values()) if t in vocab]
    byte_level = {"type": "ByteLevel", "add_prefix_space": False, "trim_offsets": True, "use_regex": True}

    def template(*pieces: str) -> list[dict]:
        return [{"Sequence": {"id": p, "type_id": 0}} if p in "AB" else {"SpecialToken": {"id": p, "type_id": 0}}
                for p in pieces]  # fmt: skip

    return {
        "version": "1.0",
        "truncation": None,
        "padding": None,
        "added_tokens": [
            {"id": vocab[t], "content": t, "single_word": False, "lstrip": False, "rstrip": False, "normalized": False,
             "special": True}
            for t in specials
        ],  # fmt: skip
        "normalizer": {"type": "Sequence", "normalizers": [
            {"type": "NFC"}, {"type": "Replace", "pattern": {"Regex": r"\s+"}, "content": " "}, {"type": "Lowercase"},
        ]},  # fmt: skip
        "pre_tokenizer": {"type": "Sequence", "pretokenizers": [
            {"type": "Split", "pattern": {"Regex": CLIP_SPLIT_PATTERN}, "behavior": "Removed", "invert": True},
            byte_level,
        ]},  # fmt: skip
        "post_processor": {
            "type": "TemplateProcessing",
            "single": template(bos, "A", eos),
            "pair": template(bos, "A", eos, "B", eos),
            "special_tokens": {t: {"id": t, "ids": [vocab[t]], "tokens": [t]} for t in dict.fromkeys((bos, eos))},
        },
        "decoder": dict(byte_level, add_prefix_space=True),
        "model": {
            "type": "BPE", "dropout": None, "unk_token": special["unk_token"], "continuing_subword_prefix": "",
            "end_of_word_suffix": "</w>", "fuse_unk": False, "byte_fallback": False, "vocab": vocab,
            "merges": [f"{a} {b}" for a, b in merges],
        },  # fmt: skip
    }


def build_clip_pipeline(vocab: dict[str, int], merges: list[tuple[str, str]], special: dict[str, str]) -> FastTokenizer:
    """CLIP's tokenizer from its vocabulary, merges and special tokens (:func:`clip_tokenizer_document`)."""
    import json

    return FastTokenizer.from_json(json.dumps(clip_tokenizer_document(vocab, merges, special), ensure_ascii=False))


def _special_tokens(folder: Path) -> tuple[dict[str, str], int | None]:
    special = dict(DEFAULT_SPECIAL)
    max_length: int | None = None
    for name in ("special_tokens_map.json", "tokenizer_config.json"):
        path = folder / name
        if not path.is_file():
            continue
        data = read_json_object(path, fix="re-export the tokenizer")
        for key in DEFAULT_SPECIAL:
            text = _token_text(data.get(key))
            if text is not None:
                special[key] = text
        length = data.get("model_max_length")
        if isinstance(length, int) and 0 < length < 100_000:
            max_length = length
    return special, max_length


def load_clip_tokenizer(folder: str | Path, max_length: int | None = None) -> ClipTokenizer:
    """The CLIP tokenizer of an export's ``tokenizer/`` folder.

    Args:
        folder: holds ``vocab.json`` + ``merges.txt`` (and optional ``tokenizer_config.json``,
            ``special_tokens_map.json``), or a ``tokenizer.json``.
        max_length: sequence length; default the config's ``model_max_length``, else 77.

    Raises:
        ConfigError: missing or unreadable files, or special tokens absent from the vocabulary.
    """
    folder = Path(folder)
    special, config_length = _special_tokens(folder)
    length = int(max_length or config_length or 77)
    vocab_path, merges_path = folder / "vocab.json", folder / "merges.txt"
    if vocab_path.is_file() and merges_path.is_file():
        vocab = read_json_object(vocab_path, fix="re-export the tokenizer")
        merges = []
        for number, line in enumerate(read_text_file(merges_path, what="merges file", error=ConfigError).splitlines(), start=1):
            if not line.strip() or line.startswith("#version"):
                continue
            parts = line.split()
            if len(parts) != 2:
                raise ConfigError(f"{merges_path} line {number} is {line!r}; each merge is two tokens")
            merges.append((parts[0], parts[1]))
        tok = build_clip_pipeline({str(k): int(v) for k, v in vocab.items()}, merges, special)
    elif (folder / "tokenizer.json").is_file():
        try:
            tok = FastTokenizer.from_file(folder / "tokenizer.json")
        except Exception as exc:  # the library raises its own exception types
            raise ConfigError(f"{folder / 'tokenizer.json'} is not a tokenizer file ({exc})") from None
        tok.clear_length()
    else:
        raise ConfigError(
            f"{folder} has no tokenizer: expected vocab.json + merges.txt (or tokenizer.json) from the export"
        )
    for key in ("pad_token", "bos_token", "eos_token"):
        if tok.token_to_id(special[key]) is None:
            raise ConfigError(f"{folder}: the {key} {special[key]!r} is not in the vocabulary; fix its config files")
    base = ClipTokenizer(tok, length, special["pad_token"], special["bos_token"], special["eos_token"], folder)
    return configure_length(tok, length, base)
