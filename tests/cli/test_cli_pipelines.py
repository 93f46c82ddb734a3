"""``gaussedit pipelines`` and plugin logging in the CLI."""

from __future__ import annotations

import logging

import tomllib

from gaussedit.cli.main import _configure_logging, main


def test_pipelines_lists_builtins_with_descriptions(capsys):
    assert main(["pipelines"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [line.split()[0] for line in lines]
    assert "mock" in names and "sd-mvdream" in names
    assert any(line.startswith("mock ") and "mock-shape" in line for line in lines)


def test_pipelines_show_prints_the_toml(capsys):
    assert main(["pipelines", "show", "mock"]) == 0
    text = capsys.readouterr().out
    assert tomllib.loads(text)["guidance"]["name"] == "sds"
    assert main(["pipelines", "show", "nope"]) == 2
    assert "unknown built-in pipeline 'nope'" in capsys.readouterr().err


def test_plugin_loggers_share_gaussedit_handler(monkeypatch):
    import gaussedit.cli.main as cli

    monkeypatch.setattr(cli, "plugin_logger_names", lambda: ["some_plugin"])
    _configure_logging(debug=False, quiet=True)
    ours, plugin = logging.getLogger("gaussedit"), logging.getLogger("some_plugin")
    assert plugin.handlers == ours.handlers and plugin.level == ours.level == logging.WARNING
    _configure_logging(debug=True, quiet=False)
    assert plugin.level == logging.DEBUG
    assert logging.getLogger("numba").level == logging.NOTSET  # third-party loggers are left alone
