"""No write through a link planted in an output directory (issue 22).

Every attack plants a symbolic link (to a victim file outside the directory, and
dangling) or a hard link to the victim at a name the code writes, runs the real code
path (a tiny sweep: hover, 1 run, 2 slots; the CLI's compare), and checks that the
victim is byte-identical, that no dangling target was created, and that the outcome
is either a clear ``UnsafePathError`` (a ``ValueError``; exit 2 from the CLI) or a
correct result with the link replaced by a regular file.
"""

from __future__ import annotations

import os
import re
import stat

import pytest

from evaluation import cli
from evaluation.harness import run_sweep
from evaluation.store import DirectoryLock, policy_slug, run_paths
from mapopt import ScenarioConfig, storage
from mapopt.storage import UnsafePathError, atomic_write, make_directory, open_lock_file

CFG = ScenarioConfig(area_size_m=100.0, max_altitude_m=60.0, n_ues=12)
VICTIM_BYTES = b"victim: must not change\n"


def _sweep(out, plots=False):
    return run_sweep(
        CFG, ["hover"], runs=1, steps=2, seed=3, out_dir=out, progress=False, plots=plots
    )


def _scores(summary):
    return {
        p: {k: v for k, v in s.to_dict().items() if not k.startswith("decision_ms")}
        for p, s in summary.policies.items()
    }


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """The scores of the tiny sweep in a directory nobody tampered with."""
    return _scores(_sweep(tmp_path_factory.mktemp("clean"), plots=True))


@pytest.fixture
def victim(tmp_path):
    path = tmp_path / "outside" / "victim.txt"
    path.parent.mkdir()
    path.write_bytes(VICTIM_BYTES)
    return path


def _plant(kind, at, victim):
    """A link of ``kind`` at ``at``; returns the path a dangling link points to (or None)."""
    at.parent.mkdir(parents=True, exist_ok=True)
    if kind == "symlink":
        at.symlink_to(victim)
    elif kind == "dangling":
        target = victim.parent / f"created-{at.name}"
        at.symlink_to(target)
        return target
    else:
        os.link(victim, at)
    return None


def _untouched(victim, dangling):
    assert victim.read_bytes() == VICTIM_BYTES
    if dangling is not None:
        assert not dangling.exists() and not dangling.is_symlink()


KINDS = ("symlink", "dangling", "hardlink")

# -- the lock ------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_a_link_at_the_lock_is_refused(kind, tmp_path, victim):
    out = tmp_path / "out"
    dangling = _plant(kind, out / ".lock", victim)
    what = "a hard link" if kind == "hardlink" else "a symbolic link"
    with pytest.raises(UnsafePathError, match=re.escape(f"{out / '.lock'} is {what}")):
        _sweep(out)
    _untouched(victim, dangling)
    assert not (out / "runs").exists()  # refused before any run
    with pytest.raises(UnsafePathError):
        DirectoryLock(out).acquire()


@pytest.mark.parametrize("kind", ("directory", "fifo"))
def test_a_lock_that_is_not_a_regular_file_is_refused(kind, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    if kind == "directory":
        (out / ".lock").mkdir()
    else:
        os.mkfifo(out / ".lock")
    with pytest.raises(UnsafePathError, match=r"\.lock (cannot be opened|is not a regular)"):
        DirectoryLock(out).acquire()


def test_the_cli_refuses_a_planted_lock_with_exit_2(tmp_path, victim, capsys):
    out = tmp_path / "out"
    _plant("symlink", out / ".lock", victim)
    argv = ["compare", "--policies", "hover", "--runs", "1", "--steps", "2", "--out", str(out)]
    assert cli.main([*argv, "--no-progress", "--no-plots"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a symbolic link; refusing to write through it" in err[0], err
    _untouched(victim, None)


# -- directories ---------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ("symlink", "dangling"))
@pytest.mark.parametrize("where", ("runs", "slug"))
def test_a_linked_run_directory_is_refused(where, kind, tmp_path):
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    elsewhere.mkdir()
    at = out / "runs" if where == "runs" else out / "runs" / policy_slug("hover")
    at.parent.mkdir(parents=True)
    target = elsewhere if kind == "symlink" else tmp_path / "dangling-target"
    at.symlink_to(target, target_is_directory=True)
    with pytest.raises(UnsafePathError, match=re.escape(f"{at} is a symbolic link")):
        _sweep(out)
    assert list(elsewhere.iterdir()) == [] and not (tmp_path / "dangling-target").exists()


def test_a_directory_at_a_file_name_is_refused(tmp_path):
    out = tmp_path / "out"
    (out / "summary.json").mkdir(parents=True)
    with pytest.raises(UnsafePathError, match=re.escape(f"{out / 'summary.json'} cannot be")):
        _sweep(out)


# -- every file the sweep writes -------------------------------------------------------------

FILES = (
    "sweep.json",
    "summary.json",
    "per_slot.csv",
    "sum_rate.png",
    "load.png",
    "trajectories.png",
    "run.npz",
    "run.json",
)


def _file(out, name):
    npz, js = run_paths(out, "hover", 0)
    return {"run.npz": npz, "run.json": js}.get(name, out / name)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", FILES)
def test_a_link_at_an_output_file_is_replaced_not_followed(name, kind, tmp_path, victim, clean):
    out = tmp_path / "out"
    at = _file(out, name)
    dangling = _plant(kind, at, victim)
    assert _scores(_sweep(out, plots=True)) == clean  # the true numbers
    _untouched(victim, dangling)
    info = os.lstat(at)
    assert stat.S_ISREG(info.st_mode) and info.st_nlink == 1  # the link itself was replaced


def test_a_resumed_sweep_replaces_a_link_at_a_stored_run(tmp_path, victim, clean, capsys):
    out = tmp_path / "out"
    _sweep(out)
    js = run_paths(out, "hover", 0)[1]
    js.unlink()
    js.symlink_to(victim)
    capsys.readouterr()
    assert _scores(_sweep(out, plots=True)) == clean
    assert "unreadable record" in capsys.readouterr().err
    _untouched(victim, None)
    assert not js.is_symlink()


# -- temporaries -----------------------------------------------------------------------------


def test_a_link_at_a_temporary_name_is_skipped(tmp_path, victim, monkeypatch, clean):
    out = tmp_path / "out"
    names = iter(["0" * 16] * 3)
    real = storage.secrets.token_hex
    monkeypatch.setattr(storage.secrets, "token_hex", lambda n: next(names, None) or real(n))
    for name in ("summary.json", "sweep.json"):
        _plant("symlink", out / f".{name}.{'0' * 16}.tmp", victim)
    assert _scores(_sweep(out)) == clean
    _untouched(victim, None)


def test_no_free_temporary_name_is_a_clear_error(tmp_path, victim, monkeypatch):
    monkeypatch.setattr(storage.secrets, "token_hex", lambda n: "0" * 16)
    _plant("dangling", tmp_path / f".x.json.{'0' * 16}.tmp", victim)
    with pytest.raises(UnsafePathError, match="no free temporary name beside"):
        atomic_write(tmp_path / "x.json", lambda f: f.write(b"{}"), root=tmp_path)
    assert not (tmp_path / "x.json").exists()


# -- the whole compare ---------------------------------------------------------------------


def _tree(root):
    return {
        str(p.relative_to(root)): (p.is_symlink(), p.read_bytes() if p.is_file() else None)
        for p in sorted(root.rglob("*"))
    }


def test_a_compare_writes_nothing_outside_out(tmp_path, capsys):
    """Links to a sibling directory planted at every name the compare writes: the sibling
    is the same after (content, names, and no new file)."""
    out, sibling = tmp_path / "out", tmp_path / "sibling"
    sibling.mkdir()
    for name in FILES:
        (sibling / name).write_bytes(VICTIM_BYTES)
        at = _file(out, name)
        at.parent.mkdir(parents=True, exist_ok=True)
        at.symlink_to(sibling / name)
    before = _tree(sibling)
    argv = ["compare", "--policies", "hover", "--runs", "1", "--steps", "2", "--out", str(out)]
    assert cli.main([*argv, "--no-progress"]) == 0, capsys.readouterr().err
    assert _tree(sibling) == before
    for name in FILES:
        assert not _file(out, name).is_symlink()


# -- the report writers ----------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_the_report_writers_replace_a_planted_link(kind, tmp_path, victim):
    from evaluation.plots import new_figure, save_png
    from evaluation.store import write_csv, write_text

    out = tmp_path / "out"
    planted = [_plant(kind, out / n, victim) for n in ("a.md", "b.csv", "c.png")]
    write_text(out / "a.md", "text\n", root=out)
    write_csv(out / "b.csv", ("x",), [(1,)], root=out)
    save_png(new_figure(1, 1), out / "c.png", root=out)
    for dangling in planted:
        _untouched(victim, dangling)
    assert (out / "a.md").read_text() == "text\n" and (out / "b.csv").read_text() == "x\n1\n"
    assert (out / "c.png").read_bytes()[:4] == b"\x89PNG"


def _study_run(study_name, settings, out):
    from evaluation import study

    return study.run(study_name, settings, out, progress=False, log=lambda text: None)


def _extra_settings(**changes):
    from evaluation import study

    return study.study_settings("reproduce", quick=True, figures=("extra",), **changes)


def test_reproduce_refuses_a_linked_figures_directory(tmp_path):
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    elsewhere.mkdir()
    out.mkdir()
    (out / "figures").symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(UnsafePathError, match=re.escape(f"{out / 'figures'} is a symbolic")):
        _study_run("reproduce", _extra_settings(), out)
    assert list(elsewhere.iterdir()) == []


@pytest.mark.parametrize("where", ["sweeps", "sweeps/name"])
def test_reproduce_refuses_a_linked_sweeps_directory(where, tmp_path):
    """A link planted at ``out/sweeps`` or ``out/sweeps/<name>`` is refused before any run."""
    from evaluation import study

    s = _extra_settings()
    name = next(iter(study.estimate("reproduce", s, tmp_path / "none")["per_experiment_cpu_s"]))
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    elsewhere.mkdir()
    link = out / where.replace("name", name)
    link.parent.mkdir(parents=True)
    link.symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(UnsafePathError, match=re.escape(f"{link} is a symbolic link")):
        _study_run("reproduce", s, out)
    assert list(elsewhere.iterdir()) == []
    assert not (out / "results.md").exists()


def test_robustness_refuses_a_link_below_the_paper_dir(tmp_path):
    """robustness's --paper-dir is the write root of the paper side's sweeps."""
    from evaluation import study

    paper, elsewhere = tmp_path / "paper", tmp_path / "elsewhere"
    elsewhere.mkdir()
    paper.mkdir()
    (paper / "reproduce.json").write_text('{"settings": {"preset": "paper"}}')
    (paper / "sweeps").symlink_to(elsewhere, target_is_directory=True)
    s = study.study_settings("robustness", quick=True, paper_dir=str(paper))
    with pytest.raises(UnsafePathError, match=re.escape(f"{paper / 'sweeps'} is a symbolic")):
        _study_run("robustness", s, tmp_path / "out")
    assert list(elsewhere.iterdir()) == []


@pytest.mark.parametrize("kind", KINDS)
def test_the_study_reports_replace_a_planted_link(kind, tmp_path, victim):
    """A link planted at a report file or a figure of ``mapopt reproduce`` (figure 3: no
    sweep) is replaced by a regular file; its target is never written."""
    from evaluation import study

    out = tmp_path / "out"
    names = ("results.md", "reproduce.json", "figures/fig3_learning.png")
    names += ("figures/fig3_learning.csv",)
    planted = [_plant(kind, out / n, victim) for n in names]
    _study_run("reproduce", study.study_settings("reproduce", figures=("3",)), out)
    for dangling in planted:
        _untouched(victim, dangling)
    for name in names:
        path = out / name
        assert not path.is_symlink() and path.stat().st_nlink == 1 and path.stat().st_size > 0
    assert sorted(p.name for p in victim.parent.iterdir()) == ["victim.txt"]


def test_a_busy_sweep_directory_is_refused(tmp_path):
    """Each sweep of a study holds its directory's lock: a second writer is refused."""
    from evaluation import study
    from evaluation.store import DirectoryBusy

    s = study.study_settings("reproduce", figures=("scale",), scale_maps=2, scale_ues=5,
                             scale_runs=1, scale_steps=2, jobs=1)  # fmt: skip
    sweep = tmp_path / "out" / "sweeps" / "scale-M2-K5"
    sweep.mkdir(parents=True)
    with DirectoryLock(sweep):
        with pytest.raises(DirectoryBusy):
            _study_run("reproduce", s, tmp_path / "out")
    assert not (sweep / "runs").exists()


# -- mapopt.storage itself ---------------------------------------------------------------


def test_storage_refuses_paths_outside_the_root(tmp_path):
    with pytest.raises(UnsafePathError, match="is not inside"):
        atomic_write(tmp_path / "x", lambda f: None, root=tmp_path / "sub")
    with pytest.raises(UnsafePathError, match=r"leaves .*'\.\.'"):
        atomic_write(tmp_path / "sub" / ".." / "x", lambda f: None, root=tmp_path)
    with pytest.raises(UnsafePathError, match="does not name a file"):
        atomic_write(tmp_path / "..", lambda f: None)
    assert issubclass(UnsafePathError, ValueError)


def test_storage_refuses_a_link_between_root_and_file(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "b").symlink_to(tmp_path / "real", target_is_directory=True)
    with pytest.raises(UnsafePathError, match=re.escape(f"{tmp_path / 'a' / 'b'} is a symbolic")):
        atomic_write(tmp_path / "a" / "b" / "c" / "x", lambda f: f.write(b"1"), root=tmp_path)
    with pytest.raises(UnsafePathError, match="is a symbolic link"):
        make_directory(tmp_path / "a" / "b" / "c", root=tmp_path)
    assert list((tmp_path / "real").iterdir()) == []
    (tmp_path / "file").write_bytes(b"")
    with pytest.raises(UnsafePathError, match="is not a directory"):
        make_directory(tmp_path / "file" / "d", root=tmp_path)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    atomic_write(tmp_path / "x", lambda f: f.write(b"old"), root=tmp_path)

    def fail(f):
        f.write(b"partial")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        atomic_write(tmp_path / "x", fail, root=tmp_path)
    assert (tmp_path / "x").read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["x"]


def test_the_lock_file_is_a_private_descriptor(tmp_path):
    fd = open_lock_file(tmp_path / ".lock", root=tmp_path)
    try:
        assert not os.get_inheritable(fd)
        assert stat.S_ISREG(os.fstat(fd).st_mode)
    finally:
        os.close(fd)


@pytest.mark.parametrize("planted", ["sweeps", "sweeps/a"])
def test_a_sweep_below_a_write_root_refuses_a_link_between_them(tmp_path, planted):
    """``run_sweep(write_root=...)`` walks every write (the lock included) from the root, so
    a directory swapped for a link after its caller checked it is refused, not followed."""
    root, elsewhere = tmp_path / "out", tmp_path / "outside"
    elsewhere.mkdir()
    (root / planted).parent.mkdir(parents=True, exist_ok=True)
    (root / planted).symlink_to(elsewhere, target_is_directory=True)
    out = root / "sweeps" / "a"
    with pytest.raises(UnsafePathError, match="is a symbolic link"):
        run_sweep(
            CFG, ["hover"], 1, 2, 3, out_dir=out, progress=False, plots=False, write_root=root
        )
    assert list(elsewhere.iterdir()) == []


def test_a_sweep_below_a_write_root_gives_the_same_scores(tmp_path, clean):
    out = tmp_path / "out" / "sweeps" / "a"
    summary = run_sweep(
        CFG, ["hover"], 1, 2, 3, out_dir=out, progress=False, plots=True, write_root=out.parents[1]
    )
    assert _scores(summary) == clean
    assert (out / "sum_rate.png").is_file() and (out / ".lock").is_file()


def test_a_sweep_outside_its_write_root_is_refused(tmp_path):
    with pytest.raises(UnsafePathError, match="is not inside root"):
        run_sweep(
            CFG,
            ["hover"],
            1,
            2,
            3,
            out_dir=tmp_path / "a",
            progress=False,
            write_root=tmp_path / "b",
        )
