import textwrap
from importlib.metadata import EntryPoint

import pytest

from gaussedit.errors import ConfigError, PluginError
from gaussedit.registry import BuildContext, Registry


@pytest.fixture
def plugin_modules(tmp_path, monkeypatch):
    """Three throwaway plugin modules on sys.path: a good renderer spec, one that raises, one of the wrong type."""
    (tmp_path / "good_plugin.py").write_text(textwrap.dedent('''
        from dataclasses import dataclass
        from gaussedit.registry import ComponentSpec, hookimpl

        @dataclass
        class Cfg:
            tile_size: int = 16
            gain: float = 1.0

        class Thing:
            def __init__(self, cfg, ctx):
                self.cfg, self.ctx = cfg, ctx

        SPEC = ComponentSpec(kind="renderer", description="a test renderer", config=Cfg, build=Thing)
        MODEL = ComponentSpec(kind="model", description="wrong kind", config=Cfg, build=Thing)
        NOT_A_SPEC = object()

        class Hooks:
            """Counts iterations."""
            def __init__(self):
                self.steps = []
            @hookimpl
            def gaussedit_iteration_end(self, step, losses):
                self.steps.append(step)

        HOOKS = Hooks()
    '''))
    (tmp_path / "broken_plugin.py").write_text("raise RuntimeError('cannot load weights')\n")
    monkeypatch.syspath_prepend(str(tmp_path))


def eps(*items):
    return [EntryPoint(name, value, group) for name, value, group in items]


R, H, M = "gaussedit.renderers", "gaussedit.hooks", "gaussedit.models"


def test_create_validates_and_builds(plugin_modules):
    reg = Registry(eps(("mine", "good_plugin:SPEC", R)))
    thing = reg.create("renderer", "mine", {"tile_size": 8})
    assert thing.cfg.tile_size == 8 and thing.cfg.gain == 1.0
    assert isinstance(thing.ctx, BuildContext) and thing.ctx.registry is reg
    with pytest.raises(ConfigError, match=r"renderer\.tile_sz: unknown key; did you mean 'tile_size'"):
        reg.create("renderer", "mine", {"tile_sz": 8})
    with pytest.raises(ConfigError, match=r"renderer\.gain: .*valid number, got str"):
        reg.create("renderer", "mine", {"gain": "loud"})


def test_unknown_name_lists_group_and_close_names(plugin_modules):
    reg = Registry(eps(("cpu-fast", "good_plugin:SPEC", R), ("torch", "good_plugin:SPEC", R)))
    with pytest.raises(PluginError, match=r"unknown renderer 'cpu-fsat' in entry-point group 'gaussedit.renderers'; did you mean 'cpu-fast'"):
        reg.spec("renderer", "cpu-fsat")
    with pytest.raises(PluginError, match="unknown component kind"):
        reg.names("shader")


def test_broken_plugins_are_isolated(plugin_modules):
    reg = Registry(
        eps(
            ("good", "good_plugin:SPEC", R),
            ("bad", "broken_plugin:SPEC", R),
            ("odd", "good_plugin:NOT_A_SPEC", R),
            ("kind", "good_plugin:MODEL", R),
            ("missing", "no_such_module_xyz:SPEC", M),
        )
    )
    infos = {i.name: i for i in reg.plugins()}
    assert infos["good"].status == "ok" and infos["good"].description == "a test renderer"
    assert infos["bad"].status == "broken" and "RuntimeError: cannot load weights" in infos["bad"].error
    assert "must be a gaussedit.registry.ComponentSpec" in infos["odd"].error
    assert "of kind 'model'" in infos["kind"].error
    assert "ModuleNotFoundError" in infos["missing"].error
    with pytest.raises(PluginError, match="broken: RuntimeError: cannot load weights"):
        reg.create("renderer", "bad")
    assert reg.create("renderer", "good").cfg.tile_size == 16


def test_hooks_are_registered_and_called(plugin_modules):
    import good_plugin

    reg = Registry(eps(("counter", "good_plugin:HOOKS", H), ("bad-hooks", "broken_plugin", H)))
    pm = reg.hook_manager()
    pm.hook.gaussedit_iteration_end(step=3, losses={"loss": 1.0}, mode="local", guidance="primary")
    assert good_plugin.HOOKS.steps == [3]
    infos = {i.name: i for i in reg.plugins()}
    assert infos["counter"].status == "ok" and infos["counter"].description == "Counts iterations."
    assert infos["bad-hooks"].status == "broken"


def test_builtin_components_are_declared():
    reg = Registry()
    assert "torch" in reg.names("renderer")
    assert {"mock-shape", "mock-janus", "mock-multiview", "mock-random"} <= set(reg.names("model"))
    assert {"ddpm", "ddim"} <= set(reg.names("sampler"))
    assert "sds" in reg.names("guidance") and "orbit" in reg.names("view_sampler")


def test_models_are_shared_within_a_context_per_validated_config(plugin_modules):
    import dataclasses

    import torch

    reg = Registry(eps(("m", "good_plugin:MODEL", M), ("r", "good_plugin:SPEC", R)))
    ctx = BuildContext(registry=reg)
    a = reg.create("model", "m", {"tile_size": 8}, ctx)
    assert reg.create("model", "m", {"tile_size": 8, "gain": 1.0}, ctx) is a  # same validated config
    assert reg.create("model", "m", {"tile_size": 4}, ctx) is not a  # other parameters: another instance
    assert reg.create("model", "m", {"tile_size": 8}, BuildContext(registry=reg)) is not a  # another context
    assert reg.create("model", "m", {"tile_size": 8}) is not a  # no context: nothing is shared
    f64 = dataclasses.replace(ctx, dtype=torch.float64)  # shares the cache dict, not the dtype
    assert f64.cache is ctx.cache and reg.create("model", "m", {"tile_size": 8}, f64) is not a
    assert reg.create("renderer", "r", {}, ctx) is not reg.create("renderer", "r", {}, ctx)  # only models
    assert len(ctx.cache) == 3
