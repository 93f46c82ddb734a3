"""Reading the small JSON files of a model export (configs, tokenizer files) with one-line errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from gaussedit.errors import ConfigError
from gaussedit.text_files import read_text_file


def read_json_object(path: Path, *, missing_ok: bool = False, fix: str = "re-export the model") -> dict[str, Any]:
    """The JSON object in ``path`` ({} for a missing file when ``missing_ok``).

    Raises:
        ConfigError: the file is missing (unless ``missing_ok``), unreadable, not JSON, or not an object; the
            message ends with ``fix``.
    """
    if missing_ok and not path.is_file():
        return {}
    text = read_text_file(path, what="JSON file", error=ConfigError)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path} is not readable JSON ({exc}); {fix}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path} holds {type(data).__name__}, not a JSON object; {fix}")
    return data
