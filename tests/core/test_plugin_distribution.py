"""Real distributions, pip-installed into a temporary folder, found through entry points by name."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gaussedit.testing import pip_install, write_distribution

REPO = Path(__file__).resolve().parents[2]


def run_python(target: Path, code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(target)}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)


def run_cli(target: Path, *args: str) -> subprocess.CompletedProcess:
    return run_python(target, f"import sys; from gaussedit.cli.main import main; sys.exit(main({list(args)!r}))")


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The example plugin plus a distribution whose module raises on import, both pip-installed."""
    root = tmp_path_factory.mktemp("dists")
    broken = write_distribution(
        root / "broken-dist", "broken-gaussedit-plugin",
        {"broken_gaussedit_plugin/__init__.py": "raise ImportError('needs libfoo.so')\n"},
        {"gaussedit.renderers": {"broken-renderer": "broken_gaussedit_plugin:SPEC"}}, version="9.9.9",
    )  # fmt: skip
    target = root / "site"
    pip_install(target, REPO / "examples" / "gaussedit-example-plugin", broken)
    return target


def test_example_plugin_found_by_name_and_used_from_config(installed, tmp_path):
    pipeline = tmp_path / "p.toml"
    pipeline.write_text('[guidance]\nname = "sds"\nmodel = "example-flat-color"\nmodel_params = { color = [1.0, 0.0, 0.0] }\n')
    code = textwrap.dedent(f'''
        import torch
        from gaussedit.config import ComponentRef, load_pipeline_mapping
        from gaussedit.registry import Registry
        from gaussedit.cameras.camera import Cameras
        from gaussedit.protocols import Prompt
        data, _ = load_pipeline_mapping({str(pipeline)!r})
        ref = ComponentRef.from_table(data["guidance"], "guidance")
        reg = Registry()
        model = reg.create("model", "example-flat-color", {{"color": [1.0, 0.0, 0.0]}})
        guidance = reg.create("guidance", ref.name, ref.params)
        image = torch.full((1, 32, 32, 3), 0.5, requires_grad=True)
        cams = Cameras(torch.eye(4)[None], torch.eye(3)[None], 32, 32)
        out = guidance(image, Prompt("anything"), cams, timestep_range=(0.02, 0.98), generator=torch.Generator().manual_seed(0))
        out["loss_sds"].backward()
        g = image.grad[0].mean(dim=(0, 1))
        print(model.name, float(g[0]) < 0, float(g[1]) > 0, float(g[2]) > 0)
    ''')
    result = run_python(installed, code)
    assert result.returncode == 0, result.stderr
    # The descent direction (-grad) raises red and lowers green and blue: towards the plugin's colour.
    assert result.stdout.split() == ["example-flat-color", "True", "True", "True"]


def test_broken_distribution_listed_while_plugins_exits_zero(installed):
    result = run_cli(installed, "plugins", "--json")
    assert result.returncode == 0, result.stderr
    rows = {(r["kind"], r["name"]): r for r in json.loads(result.stdout)}
    broken = rows[("renderer", "broken-renderer")]
    assert broken["status"] == "broken" and broken["distribution"] == "broken-gaussedit-plugin"
    assert broken["version"] == "9.9.9" and "ImportError: needs libfoo.so" in broken["error"]
    assert rows[("model", "example-flat-color")]["status"] == "ok"
    assert rows[("model", "example-flat-color")]["distribution"] == "gaussedit-example-plugin"
    assert rows[("hooks", "example-loss-logger")]["status"] == "ok"
    assert rows[("renderer", "torch")]["status"] == "ok"
    table = run_cli(installed, "plugins")
    assert table.returncode == 0 and "broken-renderer" in table.stdout and "example-flat-color" in table.stdout
