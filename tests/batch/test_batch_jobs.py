"""The jobs file: merging, sweeps, paths, and bad files rejected before any job starts (exit 2, one line naming the
job and the key, nothing written)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from batch_helpers import TINY, snapshot

from gaussedit.batch import JobsFileError, load_jobs
from gaussedit.batch.jobs import expand_jobs, name_part, parse_memory, toml_value
from gaussedit.cli.main import main

SETS = ", ".join(f'"{item}"' for item in TINY)


@pytest.fixture()
def folder(demo, tmp_path) -> Path:
    from gaussedit.io import save_scene

    save_scene(demo.gaussians, tmp_path / "scene.ply")
    return tmp_path


def _jobs(demo, third: str = "", extra: str = "") -> str:
    """Three jobs; ``third`` is added to the third one's table (or replaces its name)."""
    name = 'name = "horse-c"'
    if third.startswith("name = "):
        name, third = third, ""
    return f"""
[defaults]
pipeline = "mock"
scene = "scene.ply"
roi = "{demo.roi_spec}"
iterations = 4
set = [{SETS}]

[[job]]
name = "horse-a"
prompt = "a red sphere"

[[job]]
name = "horse-b"
prompt = "a green sphere"
seed = 2

[[job]]
{name}
prompt = "a blue sphere"
{third}
{extra}"""


def _batch(capsys, folder: Path, text: str, *extra: str) -> tuple[int, str, str]:
    (folder / "jobs.toml").write_text(text, encoding="utf-8")
    code = main(["--quiet", "batch", str(folder / "jobs.toml"), "--out", str(folder / "out"), *extra])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


# ------------------------------------------------------------------------------------------------ expansion
def test_defaults_jobs_and_sweeps_expand_in_order(tmp_path):
    data = {
        "defaults": {"pipeline": "mock", "scene": "s.ply", "set": ["a.b=1"], "resources": {"cpus": 2}},
        "job": [{"name": "one", "prompt": "a cat", "set": ["c.d=2"], "resources": {"gpus": 1}}],
        "sweep": [
            {"prompt": "a dog", "grid": {"seed": [1, 2], "guidance.cfg_scale": [50, 7.5]}},
            {"name": "w", "prompt": "a cow", "grid": {"guidance.x": ["a b"], "regularizer.x": [True]}},
        ],
    }
    jobs = expand_jobs(data, tmp_path)
    assert [j.name for j in jobs] == [
        "one", "sweep1-seed=1-cfg_scale=50", "sweep1-seed=1-cfg_scale=7.5", "sweep1-seed=2-cfg_scale=50",
        "sweep1-seed=2-cfg_scale=7.5", "w-guidance.x=a_b-regularizer.x=true",
    ]  # fmt: skip
    assert [j.index for j in jobs] == [1, 2, 3, 4, 5, 6]
    one, first = jobs[0], jobs[1]
    assert one.overrides == ("a.b=1", "c.d=2") and one.scene == tmp_path / "s.ply" and one.pipeline == "mock"
    assert one.resources.cpus == 2 and one.resources.gpus == 1 and one.sweep is None
    assert first.seed == 1 and first.overrides == ("a.b=1", "guidance.cfg_scale=50") and first.sweep == 1
    assert jobs[-1].overrides == ("a.b=1", 'guidance.x="a b"', "regularizer.x=true")
    assert first.label == "job 2 'sweep1-seed=1-cfg_scale=50' (sweep 1)"


def test_paths_are_relative_to_the_jobs_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "pipe.toml").write_text("", encoding="utf-8")
    (tmp_path / "sub" / "jobs.toml").write_text(
        '[[job]]\nname = "a"\nscene = "../s.ply"\npipeline = "pipe.toml"\nprompt = "a cat"\n', encoding="utf-8"
    )
    (job,) = load_jobs(tmp_path / "sub" / "jobs.toml")
    assert job.scene == tmp_path / "sub" / ".." / "s.ply"
    assert job.pipeline == str(tmp_path / "sub" / "pipe.toml")
    assert job.threads == 1 and job.resources.cpus == 1.0  # cpus default to the job's threads


def test_helpers():
    assert name_part("a red/sphere") == "a_red_sphere" and name_part([64, 64]) == "64,64" and name_part(0.5) == "0.5"
    assert toml_value({"a": [1, 2.5, "x"]}) == '{"a" = [1, 2.5, "x"]}' and toml_value(False) == "false"
    assert parse_memory("4GiB", "j") == 4 * 1024**3 and parse_memory(1000, "j") == 1000 and parse_memory("2 MB", "j") == 2e6
    with pytest.raises(JobsFileError, match=r"j: resources\.memory: 'lots' is not a size"):
        parse_memory("lots", "j")


# ------------------------------------------------------------------------------------------------ bad files
@pytest.mark.parametrize(
    "third, extra, message",
    [
        ('promt = "x"', "", r"^job 3 'horse-c': promt: unknown key; did you mean 'prompt'\?"),
        ('scene = "missing.ply"', "", r"^job 3 'horse-c': scene: '.*missing\.ply' does not exist$"),
        ('roi = "box:1,2,3"', "", r"^job 3 'horse-c': roi: ROI 'box:1,2,3' has 3 numbers; expected 6"),
        ('roi = "box:5,5,5,6,6,6"', "", r"^job 3 'horse-c': roi: ROI box:5.* contains none of the scene's 4036 Gaussians"),
        ('set = ["edit.iteratons=5"]', "", r"^job 3 'horse-c': built-in pipeline 'mock': edit\.iteratons: unknown key"),
        ('set = ["renderer.name=warp"]', "", r"^job 3 'horse-c': unknown renderer 'warp'"),
        ('set = ["noequals"]', "", r"^job 3 'horse-c': set: --set 'noequals': expected KEY\.PATH=VALUE"),
        ('pipeline = "nope"', "", r"^job 3 'horse-c': pipeline: unknown pipeline 'nope'"),
        ("seed = 1.5", "", r"^job 3 'horse-c': seed: .*got float 1\.5"),
        ("iterations = 0", "", r"^job 3 'horse-c': iterations: must be at least 1, got 0"),
        ('image = "ref.png"', "", r"^job 3 'horse-c': category: an image prompt needs its category word"),
        ('concept = "c.safetensors"', "", r"^job 3 'horse-c': concept: concept file '.*c\.safetensors' does not exist"),
        ("resources = { cpu = 1 }", "", r"^job 3 'horse-c': resources\.cpu: unknown key; did you mean 'cpus'\?"),
        ('name = "horse-a"', "", r"^job 3 'horse-a': name: 'horse-a' is already the name of job 1 'horse-a'"),
        ('name = "a/b"', "", r"^job 3 'a/b': name: 'a/b' cannot name a run folder"),
        ("", '[[sweep]]\nprompt = "a dog"\n[sweep.grid]\nseed = []',
         r"^sweep 1: grid\.seed: expected a non-empty list of values, got \[\]"),
        ("", '[[sweep]]\nprompt = "a dog"\n[sweep.grid]\nsed = [1]', r"^sweep 1: grid\.sed: unknown key; did you mean 'seed'\?"),
        ("", '[[sweep]]\nprompt = "a dog"', r"^sweep 1: grid: missing or empty"),
        ("", '[[sweep]]\nname = "s"\nprompt = "a dog"\n[sweep.grid]\nseed = ["x"]', r"^sweep 1 's': grid: seed: .*got str 'x'"),
        ("", '[[sweep]]\nname = "s"\nprompt = "a dog"\n[sweep.grid]\nroi = ["box:9,9,9,10,10,10"]',
         r"^job 4 's-roi=box_9,9,9,10,10,10' \(sweep 1\): roi: ROI .* contains none"),
        ("", "[batch]\nx = 1", r"^batch: unknown key"),
    ],
)  # fmt: skip
def test_bad_jobs_file_exits_2_with_one_line_and_nothing_written(demo, folder, capsys, third, extra, message):
    before = snapshot(folder)
    code, out, err = _batch(capsys, folder, _jobs(demo, third, extra))
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gaussedit batch: error: "), err
    text = lines[0][len("gaussedit batch: error: "):]
    text = text.split(": ", 1)[1] if text.startswith(str(folder)) else text  # the jobs file's name comes first
    assert re.search(message, text), lines[0]
    assert out == ""
    after = snapshot(folder)
    assert after.keys() - before.keys() == {"jobs.toml"} and not (folder / "out").exists()


def test_bad_toml_and_options(demo, folder, capsys):
    code, _, err = _batch(capsys, folder, "[[job]\nname = 1")
    assert code == 2 and "invalid TOML" in err and len(err.strip().splitlines()) == 1
    code, _, err = _batch(capsys, folder, _jobs(demo), "--workers", "0")
    assert code == 2 and "--workers must be at least 1, got 0" in err
    code, _, err = _batch(capsys, folder, _jobs(demo), "--ray-cpus", "2")
    assert code == 2 and "--ray-cpus sizes a --ray local instance" in err
    (folder / "out").mkdir()
    (folder / "out" / "notes.txt").write_text("mine", encoding="utf-8")
    code, _, err = _batch(capsys, folder, _jobs(demo))
    assert code == 2 and "is not empty and holds no batch.json" in err
    assert sorted(p.name for p in (folder / "out").iterdir()) == ["notes.txt"]


def test_missing_ray_is_one_line_naming_the_extra(demo, folder, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError, as without the extra
    code, _, err = _batch(capsys, folder, _jobs(demo), "--ray", "local")
    assert code == 2, err
    assert err.strip() == "gaussedit batch: error: --ray needs Ray, an optional dependency: pip install gaussedit[ray]"
    assert not (folder / "out").exists()


def test_dry_run_lists_the_expanded_jobs_and_writes_nothing(demo, folder, capsys):
    extra = '[[sweep]]\nname = "s"\nprompt = "a dog"\n[sweep.grid]\nseed = [4, 5]'
    code, out, err = _batch(capsys, folder, _jobs(demo, extra=extra), "--dry-run")
    assert code == 0, err
    for name in ("horse-a", "horse-b", "horse-c", "s-seed=4", "s-seed=5"):
        assert name in out
    assert out.count("start") == 5 and not (folder / "out").exists()


def test_the_core_never_imports_ray(demo, folder):
    (folder / "jobs.toml").write_text(_jobs(demo), encoding="utf-8")
    code = (
        "import sys; from gaussedit.cli.main import main; import gaussedit.batch, gaussedit.batch.local; "
        f"rc = main(['-q', 'batch', {str(folder / 'jobs.toml')!r}, '--out', {str(folder / 'out')!r}, '--dry-run']); "
        "assert rc == 0, rc; assert 'ray' not in sys.modules, 'ray was imported'"
    )
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr


def test_the_example_jobs_file_expands_as_documented():
    root = Path(__file__).resolve().parents[2]
    jobs = load_jobs(root / "examples" / "batch" / "jobs.toml")
    assert [j.name for j in jobs] == [
        "red-sphere", "red-sphere-local-only", "colour-prompt=a_green_sphere-seed=0", "colour-prompt=a_green_sphere-seed=1",
        "colour-prompt=a_yellow_sphere-seed=0", "colour-prompt=a_yellow_sphere-seed=1",
    ]  # fmt: skip
    assert jobs[1].overrides[-1] == "edit.p_local=1.0" and jobs[0].scene == root / "examples" / "batch" / "scene.ply"


def test_a_second_batch_on_the_same_folder_is_refused(demo, folder, capsys):
    import fcntl
    import os

    (folder / "out").mkdir()
    (folder / "out" / "batch.json").write_text("{}", encoding="utf-8")
    fd = os.open(folder / "out" / ".batch.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running batch holds it
        code, _, err = _batch(capsys, folder, _jobs(demo))
    finally:
        os.close(fd)
    assert code == 2 and "another gaussedit batch is running in" in err and len(err.strip().splitlines()) == 1
    assert not (folder / "out" / "jobs").exists()


def test_run_job_reports_a_failure_in_one_line(folder):
    from gaussedit.batch import JobSpec, run_job

    spec = JobSpec(name="gone", index=1, run_dir=str(folder / "run"), batch_dir=str(folder), fingerprint="x",
                   scene=str(folder / "deleted.ply"), pipeline="mock", prompt="a cat", roi="box:-1,-1,0,1,1,2")  # fmt: skip
    outcome = run_job(spec)
    assert outcome["status"] == "failed" and "deleted.ply" in outcome["error"] and "\n" not in outcome["error"]
    assert (folder / "run" / "attempts.log").read_text().count("pid=") == 1
