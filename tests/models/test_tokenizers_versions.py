"""The CLIP tokenizer gives the same ids on every ``tokenizers`` generation gaussedit supports: the oldest release
of the declared range (0.15), the pinned one and the newest major (1.x), each installed beside this interpreter's
packages (``pip install --target``, cached) and driven by the same script."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gaussedit.models.tiny import write_tiny_clip_tokenizer
from gaussedit.models.tokenizer import load_clip_tokenizer

VERSIONS = ("0.15.2", "1.0.0")
"""The declared range's lower bound and the 1.x generation (the installed pin is checked in process)."""

TEXTS = ["a red horse stands on a stone", "A   RED\n horse", "zebra V* on a stone", "", "the " * 40 + "horse"]

SCRIPT = """
import json, sys
import tokenizers
from gaussedit.models.tokenizer import load_clip_tokenizer
tok = load_clip_tokenizer(sys.argv[1], max_length=16)
new_id = tok.add_token("<v1>")
texts = json.loads(sys.argv[2]) + ["a <v1> horse"]
print(json.dumps({"version": tokenizers.__version__, "ids": tok(texts).tolist(), "new_id": new_id,
                  "tokens": tok.tokens("a <v1> horse"), "vocab": tok.vocab_size}))
"""


def _run(folder: Path, extra_path: Path | None) -> dict:
    env = dict(os.environ)
    if extra_path is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(extra_path), env.get("PYTHONPATH", "")])
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(folder), json.dumps(TEXTS)], capture_output=True,
                          text=True, env=env, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _installed(version: str) -> Path:
    """tokenizers ``version`` alone in a cached folder (``pip install --target``), for PYTHONPATH."""
    root = Path(os.environ.get("GAUSSEDIT_TEST_DEPS", Path.home() / ".cache" / "gaussedit-test-deps"))
    target = root / f"tokenizers-{version}"
    if not (target / "tokenizers").is_dir():
        done = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target",
                               str(target), f"tokenizers=={version}"], capture_output=True, text=True, timeout=600)  # fmt: skip
        if done.returncode != 0:
            pytest.skip(f"cannot install tokenizers {version} from the package index: {done.stderr.strip()[-300:]}")
    return target


@pytest.mark.slow
@pytest.mark.parametrize("version", VERSIONS)
def test_the_same_ids_on_every_tokenizers_generation(tmp_path: Path, version: str) -> None:
    folder = write_tiny_clip_tokenizer(tmp_path / "tokenizer")
    reference = _run(folder, None)
    other = _run(folder, _installed(version))
    assert other["version"] == version
    assert other["ids"] == reference["ids"] and other["new_id"] == reference["new_id"]
    assert other["tokens"] == reference["tokens"] and other["vocab"] == reference["vocab"]


@pytest.mark.smoke
def test_the_pipeline_gives_clips_pieces_on_the_installed_release(tmp_path: Path) -> None:
    """The installed release, in process: start and end tokens, byte pieces for unknown words, truncation keeping
    the end token, and an added token that is one piece (the ids the other releases must match)."""
    tok = load_clip_tokenizer(write_tiny_clip_tokenizer(tmp_path / "tokenizer"), max_length=8)
    assert tok.tokens("zebra")[:6] == ["<|startoftext|>", "z", "e", "b", "r", "a</w>"]
    long = tok.tokenizer.encode("a red horse stands on a stone in the scene")
    assert long.truncated and long.ids[-1] == tok.eos_id and len(long.ids) == 8
    short = tok.tokenizer.encode("a red")
    assert not short.truncated and short.mask == [1, 1, 1, 1, 0, 0, 0, 0]
    copy = tok.copy()
    assert copy.add_token("<v1>") == tok.vocab_size and tok.tokenizer.token_to_id("<v1>") is None
