"""[hooks.NAME] sections, per-run hook managers, blame and build failures, nested config paths."""

from __future__ import annotations

import textwrap
from importlib.metadata import EntryPoint

import pytest

from gaussedit.errors import ConfigError
from gaussedit.registry import Registry
from gaussedit.registry.failures import PluginFailure
from gaussedit.registry.hooks_config import hook_settings, run_hook_manager


@pytest.fixture
def hook_modules(tmp_path, monkeypatch):
    (tmp_path / "cfg_hooks.py").write_text(textwrap.dedent('''
        from dataclasses import dataclass
        from gaussedit.registry import hookimpl

        @dataclass
        class Cfg:
            every: int = 50

        CONFIG = Cfg
        seen = {"config": None, "steps": []}

        @hookimpl
        def gaussedit_configure(config):
            seen["config"] = config

        @hookimpl
        def gaussedit_iteration_end(step):
            seen["steps"].append(step)
    '''))
    (tmp_path / "plain_hooks.py").write_text(textwrap.dedent('''
        from gaussedit.registry import hookimpl
        steps = []

        @hookimpl
        def gaussedit_iteration_end(step):
            steps.append(step)
    '''))
    (tmp_path / "crashy_plugin.py").write_text(textwrap.dedent('''
        from dataclasses import dataclass
        from gaussedit.registry import ComponentSpec

        @dataclass
        class Cfg:
            x: int = 0

        def explode():
            raise RuntimeError("out of cheese")

        def build(cfg, ctx):
            explode()

        SPEC = ComponentSpec(kind="renderer", description="raises when built", config=Cfg, build=build)
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))


def registry():
    H = "gaussedit.hooks"
    return Registry([EntryPoint("cfg", "cfg_hooks", H), EntryPoint("plain", "plain_hooks", H),
                     EntryPoint("crashy", "crashy_plugin:SPEC", "gaussedit.renderers")])  # fmt: skip


def test_hooks_section_configures_and_disables_per_run(hook_modules):
    import cfg_hooks
    import plain_hooks

    reg = registry()
    settings = hook_settings(reg, {"cfg": {"every": 5}, "plain": {"enabled": False}})
    pm = run_hook_manager(reg, settings)
    assert cfg_hooks.seen["config"].every == 5
    pm.hook.gaussedit_iteration_end(step=1, losses={}, mode="local", guidance="primary")
    assert cfg_hooks.seen["steps"] == [1] and plain_hooks.steps == []
    reg.hook_manager().hook.gaussedit_iteration_end(step=2, losses={}, mode="local", guidance="primary")
    assert plain_hooks.steps == [2]  # the shared manager is untouched


def test_hooks_section_errors_name_the_users_path(hook_modules):
    reg = registry()
    with pytest.raises(ConfigError, match=r"hooks\.nope: unknown hook plugin \(installed hooks: cfg, plain\)"):
        hook_settings(reg, {"nope": {}})
    with pytest.raises(ConfigError, match=r"hooks\.cfg\.evry: unknown key; did you mean 'every'"):
        hook_settings(reg, {"cfg": {"evry": 5}})
    with pytest.raises(ConfigError, match=r"hooks\.plain\.every: unknown key"):
        hook_settings(reg, {"plain": {"every": 5}})
    with pytest.raises(ConfigError, match=r"hooks\.cfg\.enabled: expected bool"):
        hook_settings(reg, {"cfg": {"enabled": "no"}})


def test_set_hooks_override_is_validated_in_the_pipeline():
    from gaussedit.edit import load_edit_config

    cfg = load_edit_config("mock", ["hooks.example-loss-logger.every=5"])
    assert cfg.hooks == {"example-loss-logger": {"every": 5}}
    with pytest.raises(ConfigError, match=r"hooks\.x\.enabled: expected bool"):
        load_edit_config("mock", ["hooks.x.enabled=1"])


def test_build_failure_is_one_line_naming_the_component(hook_modules):
    reg = registry()
    with pytest.raises(PluginFailure) as info:
        reg.create("renderer", "crashy", {}, where="renderer")
    assert str(info.value) == (
        "renderer 'crashy' (unknown distribution) failed to build: RuntimeError: out of cheese (building renderer)"
    )
    assert reg.blame(info.value.error).name == "crashy"


def test_blame_ignores_gaussedit_modules(hook_modules):
    reg = registry()
    try:
        reg.create("renderer", "torch-nope")
    except Exception as exc:
        assert reg.blame(exc) is None


def test_nested_model_params_errors_quote_the_users_path():
    from gaussedit.edit import load_edit_config

    cfg = load_edit_config("mock", ["guidance.model_params.chanels=8"])
    with pytest.raises(ConfigError, match=r"^guidance\.model_params\.chanels: unknown key"):
        Registry().create("guidance", cfg.guidance.name, cfg.guidance.params, where="guidance")
