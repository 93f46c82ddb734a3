"""CLIP BPE tokenizer from an export's tokenizer files (vocab.json + merges.txt, or tokenizer.json)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gaussedit.errors import ConfigError
from gaussedit.models.tiny import write_tiny_clip_tokenizer
from gaussedit.models.tokenizer import load_clip_tokenizer


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    return write_tiny_clip_tokenizer(tmp_path / "tokenizer")


def test_pads_to_encoder_length_with_start_and_end(folder: Path) -> None:
    tok = load_clip_tokenizer(folder)
    ids = tok(["a red horse", ""])
    assert ids.shape == (2, 77) and ids.dtype.is_floating_point is False
    pieces = tok.tokens("a red horse")
    assert pieces[:5] == ["<|startoftext|>", "a</w>", "red</w>", "horse</w>", "<|endoftext|>"]
    assert ids[0, 0] == tok.bos_id and ids[0, 4] == tok.eos_id
    assert (ids[0, 5:] == tok.pad_id).all()
    assert ids[1, 0] == tok.bos_id and ids[1, 1] == tok.eos_id


def test_normalises_case_and_whitespace_like_clip(folder: Path) -> None:
    tok = load_clip_tokenizer(folder)
    assert tok(["A   RED\n horse"]).tolist() == tok(["a red horse"]).tolist()


def test_unknown_words_split_into_byte_pieces(folder: Path) -> None:
    tok = load_clip_tokenizer(folder)
    pieces = tok.tokens("zebra V*")[1:7]
    assert pieces == ["z", "e", "b", "r", "a</w>", "v</w>"]


def test_truncation_keeps_the_end_token(folder: Path) -> None:
    tok = load_clip_tokenizer(folder, max_length=8)
    ids = tok(["a red horse stands on a stone in the scene"])
    assert ids.shape == (1, 8)
    assert ids[0, -1] == tok.eos_id


def test_pad_token_comes_from_the_config_files(tmp_path: Path) -> None:
    folder = write_tiny_clip_tokenizer(tmp_path / "tok", pad_token="!")  # SD 2.x / OpenCLIP
    tok = load_clip_tokenizer(folder)
    assert tok.pad_token == "!"
    assert tok(["a"])[0, -1] == tok.tokenizer.token_to_id("!")


def test_model_max_length_from_config(tmp_path: Path) -> None:
    folder = write_tiny_clip_tokenizer(tmp_path / "tok", max_length=16)
    assert load_clip_tokenizer(folder)(["a"]).shape == (1, 16)
    assert load_clip_tokenizer(folder).with_max_length(10)(["a"]).shape == (1, 10)


def test_fast_tokenizer_json_gives_the_same_ids(folder: Path, tmp_path: Path) -> None:
    slow = load_clip_tokenizer(folder)
    fast_dir = tmp_path / "fast"
    fast_dir.mkdir()
    (fast_dir / "tokenizer.json").write_text(slow.tokenizer.to_json(), encoding="utf-8")
    for name in ("tokenizer_config.json", "special_tokens_map.json"):
        (fast_dir / name).write_text((folder / name).read_text())
    fast = load_clip_tokenizer(fast_dir)
    texts = ["a red horse", "zebra V* on a stone", ""]
    assert fast(texts).tolist() == slow(texts).tolist()


def test_added_token_is_one_piece_and_leaves_other_prompts_alone(folder: Path) -> None:
    tok = load_clip_tokenizer(folder)
    before = tok(["a red horse"]).tolist()
    new_id = tok.add_token("<v1>")
    assert new_id == tok.vocab_size - 1
    assert tok.tokens("a <v1> horse")[1:4] == ["a</w>", "<v1>", "horse</w>"]
    assert tok(["a red horse"]).tolist() == before


def test_missing_files_are_one_line_errors(tmp_path: Path, folder: Path) -> None:
    with pytest.raises(ConfigError, match="vocab.json \\+ merges.txt"):
        load_clip_tokenizer(tmp_path / "nowhere")
    (folder / "merges.txt").write_text("#version: 0.2\nonly-one-piece\n")
    with pytest.raises(ConfigError, match="line 2"):
        load_clip_tokenizer(folder)


def test_special_token_missing_from_vocab(folder: Path) -> None:
    vocab = json.loads((folder / "vocab.json").read_text())
    del vocab["<|startoftext|>"]
    (folder / "vocab.json").write_text(json.dumps(vocab))
    with pytest.raises(ConfigError, match="startoftext"):
        load_clip_tokenizer(folder)
