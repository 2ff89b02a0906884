"""``vdswarp run``: default scene, scene paths, timings JSON, checkpoint + resume == uninterrupted."""

from __future__ import annotations

import json
import os
import signal
import sys

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from vdswarp import _cmd_run, cli
from vdswarp.granular import GranularSolver
from vdswarp.usd import UsdWriter


def _last_points(path):
    st = Usd.Stage.Open(str(path))
    a = UsdGeom.Points(st.GetPrimAtPath("/World/balls")).GetPointsAttr()
    return np.array(a.Get(a.GetTimeSamples()[-1])), a.GetTimeSamples()


def test_default_is_cup_with_preview_and_timings(tmp_path):
    out = tmp_path / "c.usd"
    assert (
        cli.main(
            [
                "run",
                "--balls",
                "60",
                "--num-frames",
                "2",
                "--output",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    t = json.loads((tmp_path / "c.timings.json").read_text())
    assert t["scene"] == "cup" and t["balls"] == 60
    assert {"sph", "diagram", "resolve", "write"} <= set(t["phases"]["seconds"])
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"


def test_scene_path_and_errors(tmp_path, capsys):
    out = tmp_path / "p.usd"
    assert (
        cli.main(
            [
                "run",
                "scenes/plane.py",
                "--balls",
                "40",
                "--num-frames",
                "1",
                "--output",
                str(out),
                "--quiet",
                "--no-preview",
                "--contacts",
                "grid",
            ]
        )
        == 0
    )
    assert out.is_file()
    assert cli.main(["run", "nosuch"]) == 2
    assert "unknown scene" in capsys.readouterr().err
    assert cli.main(["run", "cup", "--output", str(tmp_path / "x.obj")]) == 2


def test_resume_equals_uninterrupted(tmp_path, monkeypatch):
    # the interrupted run wrote its checkpoint from another folder with a relative --output: the
    # resume finds sub/b.usd.parts from the output given now, not ./b.usd.parts (here a decoy of
    # another run, which the resume used to assemble into a corrupt ./b.usd, exit 0)
    common = [
        "run",
        "cylinder",
        "--balls",
        "80",
        "--num-frames",
        "4",
        "--quiet",
        "--no-preview",
        "--checkpoint-every",
        "2",
    ]
    a = tmp_path / "a.usd"
    assert cli.main(common + ["--output", str(a)]) == 0
    real = GranularSolver.step
    calls = {"n": 0}

    def failing(self, state, dt):
        calls["n"] += 1
        if calls["n"] > 13:  # during frame 4, after the checkpoint at frame 2
            raise KeyboardInterrupt
        return real(self, state, dt)

    monkeypatch.setattr(GranularSolver, "step", failing)
    sub = tmp_path / "sub"
    sub.mkdir()
    b = sub / "b.usd"
    monkeypatch.chdir(sub)
    assert cli.main(common + ["--output", "b.usd"]) == 130
    assert not b.exists() and (sub / "b.ckpt.npz").exists() and (sub / "b.usd.parts").is_dir()
    monkeypatch.setattr(GranularSolver, "step", real)
    monkeypatch.chdir(tmp_path)
    decoy = UsdWriter(tmp_path / "b.usd", fps=30.0)
    for k in range(6):
        decoy.write_frame(k, np.zeros((80, 3)), np.full(80, 0.003))
    decoy.abort()
    before = sorted((p.name, p.stat().st_size) for p in (tmp_path / "b.usd.parts").iterdir())
    # resumed from the parent folder, with the output spelled another way (the same file)
    assert cli.main(common + ["--output", "sub/./b.usd", "--resume"]) == 0
    assert not (tmp_path / "b.usd").exists() and not (sub / "b.ckpt.npz").exists()
    assert sorted((p.name, p.stat().st_size) for p in (tmp_path / "b.usd.parts").iterdir()) == before
    xa, ta = _last_points(a)
    xb, tb = _last_points(b)
    assert ta == tb == [0.0, 1.0, 2.0, 3.0, 4.0]
    np.testing.assert_array_equal(xa, xb)
    with pytest.raises(SystemExit):
        cli.main(["run", "cylinder", "--num-frames", "x"])


def _interrupt_at(monkeypatch, call, exc=KeyboardInterrupt):
    """Make GranularSolver.step raise ``exc`` on its ``call``-th call (steps 4 f - 3 .. 4 f are
    frame f's); returns a function undoing it."""
    real = GranularSolver.step
    calls = {"n": 0}

    def failing(self, state, dt):
        calls["n"] += 1
        if calls["n"] >= call:
            raise exc
        return real(self, state, dt)

    monkeypatch.setattr(GranularSolver, "step", failing)
    return lambda: monkeypatch.setattr(GranularSolver, "step", real)


SMALL_CYL = ["run", "cylinder", "--balls", "30", "--num-frames", "4", "--quiet", "--no-preview"]


def test_fresh_run_removes_a_stale_checkpoint(tmp_path, monkeypatch, capsys):
    """A checkpoint at frame 2, then the same command again without --resume, interrupted in frame
    1: the old checkpoint referred to parts the new run replaced (shorter streams; resume padded
    them with NUL bytes and exited 0 with an unreadable USD). The fresh run removes it."""
    out = tmp_path / "s.usd"
    cmd = SMALL_CYL + ["--output", str(out), "--checkpoint-every", "2"]
    undo = _interrupt_at(monkeypatch, 9)  # in frame 3
    assert cli.main(cmd) == 130
    assert (tmp_path / "s.ckpt.npz").is_file() and (tmp_path / "s.usd.parts").is_dir()
    undo()
    undo = _interrupt_at(monkeypatch, 1)  # in frame 1, before any checkpoint of this run
    assert cli.main(cmd) == 130
    undo()
    assert sorted(os.listdir(tmp_path)) == []  # no stale checkpoint, no parts nothing refers to
    capsys.readouterr()
    assert cli.main(cmd + ["--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err and not out.exists()


def test_interrupt_or_sigterm_leaves_nothing_without_a_checkpoint(tmp_path, monkeypatch, capsys):
    out = tmp_path / "i.usd"
    handler = signal.getsignal(signal.SIGTERM)
    undo = _interrupt_at(monkeypatch, 2)
    assert cli.main(SMALL_CYL + ["--output", str(out)]) == 130
    undo()
    assert os.listdir(tmp_path) == []  # the parts folder went (no checkpoint refers to it)
    # SIGTERM during the final write: handled like Ctrl-C, the hidden temporary USD removed
    real_attr = UsdWriter._attr

    def attr(self, fh, decl, stream):
        if stream == "widths":
            os.kill(os.getpid(), signal.SIGTERM)
        return real_attr(self, fh, decl, stream)

    monkeypatch.setattr(UsdWriter, "_attr", attr)
    capsys.readouterr()
    one_frame = SMALL_CYL[:4] + ["--num-frames", "1", "--quiet", "--no-preview", "--output", str(out)]
    assert cli.main(one_frame) == 143
    assert capsys.readouterr().err.strip() == "vdswarp: terminated"
    assert os.listdir(tmp_path) == []
    # with a checkpoint the parts folder stays for --resume
    assert cli.main(SMALL_CYL + ["--output", str(out), "--checkpoint-every", "1"]) == 143
    assert sorted(os.listdir(tmp_path)) == ["i.ckpt.npz", "i.usd.parts"]
    assert signal.getsignal(signal.SIGTERM) == handler  # restored after the run


@pytest.mark.parametrize("content", [b"", b"not a checkpoint\n", "truncated"])
def test_unreadable_checkpoint_is_one_line(tmp_path, capsys, content):
    ckpt = tmp_path / "u.ckpt.npz"
    if content == "truncated":
        with open(ckpt, "wb") as fh:
            np.savez(fh, positions=np.zeros((30, 3)), meta=np.array("{}"))
        ckpt.write_bytes(ckpt.read_bytes()[:300])
    else:
        ckpt.write_bytes(content)
    assert cli.main(SMALL_CYL + ["--output", str(tmp_path / "u.usd"), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"checkpoint {ckpt} is unreadable: " in err[0], err
    assert sorted(os.listdir(tmp_path)) == ["u.ckpt.npz"]


@pytest.mark.parametrize(
    ("folder", "extra", "what"),
    [
        ("o.png", [], "default preview"),
        ("o.timings.json", ["--no-preview"], "timings file"),
        ("o.ckpt.npz", ["--no-preview", "--checkpoint-every", "1"], "checkpoint"),
    ],
)
def test_derived_outputs_are_checked_before_the_run(tmp_path, monkeypatch, capsys, folder, extra, what):
    (tmp_path / folder).mkdir()
    monkeypatch.setattr(GranularSolver, "step", lambda *a: pytest.fail("the run started"))
    cmd = ["run", "plane", "--balls", "10", "--num-frames", "1", "--quiet", "--output", f"{tmp_path}/o.usd"]
    assert cli.main(cmd + extra) == 2  # (the run used to write o.usd and fail at the end)
    err = capsys.readouterr().err
    assert what in err and "is a directory" in err and len(err.strip().splitlines()) == 1
    assert os.listdir(tmp_path) == [folder]


_USER_SCENE = """
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vdswarp.granular import GranularParams, granular_sph_params
from vdswarp.scenes._common import Scene
from vdswarp.sph import SPHModel

DESCRIPTION = "two balls on the ground"


@dataclass
class Gap:
    value: float = 0.01


def add_arguments(p):
    p.add_argument("--gap", type=float, default=Gap().value)


def build(args):
    x = np.array([[0.0, 0.0, 0.01], [args.gap, 0.0, 0.01]])
    model = SPHModel(granular_sph_params(0.004), ground=0.0, domain=((-0.1, -0.1, 0), (0.1, 0.1, 0.1)),
                     device=args.device)
    return Scene("mine", model, model.state(x, radii=np.array([0.004, 0.004])), GranularParams(),
                 inside=lambda xs, rs: xs[:, 2] >= rs - 1e-6)
"""


def test_user_scene_file_named_like_a_packaged_scene(tmp_path):
    # ./cube.py of a user ran the packaged cube (250 balls); and a module with
    # `from __future__ import annotations` and a dataclass crashed (not in sys.modules)
    scene = tmp_path / "cube.py"
    scene.write_text(_USER_SCENE)
    out = tmp_path / "m.usd"
    argv = ["run", str(scene), "--num-frames", "1", "--quiet", "--no-preview", "--output", str(out)]
    assert cli.main(argv) == 0
    t = json.loads((tmp_path / "m.timings.json").read_text())
    assert t["balls"] == 2 and t["scene"] == "cube"
    (tmp_path / "two.py").write_text(_USER_SCENE)  # the dataclass alone (no packaged name)
    assert _cmd_run.resolve_scene(str(tmp_path / "two.py")).Gap().value == 0.01
    # the repository's wrapper still runs the packaged scene
    mod = _cmd_run.resolve_scene("scenes/cube.py")
    main, build = _cmd_run._scene_entry(mod, "scenes/cube.py")
    assert main.scene_name == "cube" and build.__module__ == "vdswarp.scenes.cube"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("def f(:\n", "syntax error at line 1"),
        ("raise RuntimeError('boom at import')\n", "failed to load: RuntimeError: boom at import"),
        ("x = 1\n", "must define add_arguments(parser) and build(args)"),
        ("def add_arguments(p):\n    pass\ndef build(args):\n    return 42\n", "must return a"),
    ],
)
def test_bad_scene_files_are_one_line_errors(tmp_path, capsys, text, message):
    scene = tmp_path / "bad.py"
    scene.write_text(text)
    before = set(sys.modules)
    assert cli.main(["run", str(scene), "--num-frames", "1", "--output", str(tmp_path / "o.usd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0], err
    if "syntax" in message or "failed" in message:  # a module that failed to load is not registered
        assert not {m for m in set(sys.modules) - before if m.startswith("vdswarp_user_scene")}
    assert sorted(set(os.listdir(tmp_path)) - {"__pycache__"}) == ["bad.py"]


def test_dam_break_runs_through_vdswarp_run(tmp_path, monkeypatch, capsys):
    out = tmp_path / "d.usd"
    flags = ["--device", "cpu", "--resolution", "2", "--depth-layers", "1", "--num-frames", "1", "--quiet"]
    assert cli.main(["run", "dam_break", *flags, "--output", str(out)]) == 0
    assert len(_last_points(out)[1]) == 2
    assert cli.main(["run", "scenes/dam_break.py", *flags, "--output", str(tmp_path / "d.npz")]) == 0
    assert (tmp_path / "d.npz").is_file()
    # an installed copy without the repository's scenes/ folder: a clear one-line error
    monkeypatch.setattr(_cmd_run, "REPO_SCENES", tmp_path / "nowhere")
    capsys.readouterr()
    assert cli.main(["run", "dam_break"]) == 2
    assert "dam_break is an SPH scene" in capsys.readouterr().err


@pytest.mark.parametrize("flags, message", [(["--output", "x.usd/"], "folder path"), (["--output", ""], "empty path"),
                                            (["--preview", ""], "empty path")])
def test_scene_scripts_check_paths_as_given(tmp_path, monkeypatch, capsys, flags, message):
    """``python scenes/NAME.py`` (the scene's own main, not ``vdswarp run``): Path() dropped the
    trailing slash (a file named like the folder) and "" meant the default name."""
    from vdswarp.scenes.plane import main

    monkeypatch.chdir(tmp_path)
    assert main(["--balls", "5", "--num-frames", "1", *flags]) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
