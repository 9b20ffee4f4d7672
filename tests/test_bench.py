"""The benchmarks' fairness machinery (bench/_timing.py) and their optional peers (bench/_machine.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))

import _machine  # noqa: E402  (bench/ is a folder of scripts, not a package)
from _timing import Contender, round_robin  # noqa: E402


class FakeClock:
    """A clock that only the contenders' timed calls advance, each by its set duration for that round."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _contenders(clock: FakeClock, log: list[str], durations: dict[str, list[float]]) -> list[Contender]:
    def make(label: str) -> Contender:
        rounds = iter(enumerate(durations[label], start=1))

        def solve_all():
            log.append(f"solve {label}")
            number, seconds = next(rounds)
            clock.now += seconds
            return f"output of {label} #{number}"

        return Contender(
            label,
            solve_all,
            warm_up=lambda: log.append(f"warm {label}"),
            prepare=lambda: log.append(f"prepare {label}"),
        )

    return [make(label) for label in durations]


def test_round_robin_warms_every_contender_up_then_alternates_and_reports_medians():
    clock, log = FakeClock(), []
    durations = {"A": [3.0, 1.0, 2.0], "B": [10.0, 30.0, 20.0], "C": [5.0, 5.0, 100.0]}
    timings = round_robin(_contenders(clock, log, durations), rounds=3, clock=clock)

    warm_ups = [entry for entry in log if entry.startswith("warm")]
    assert warm_ups == ["warm A", "warm B", "warm C"]
    assert log.index("warm C") < log.index("solve A"), "every warm-up comes before the first timed call"
    solves = [entry.split()[1] for entry in log if entry.startswith("solve")]
    assert solves == ["A", "B", "C"] * 3
    for index, entry in enumerate(log):
        if entry.startswith("solve"):
            assert log[index - 1] == f"prepare {entry.split()[1]}", "prepare runs just before each timed call"

    assert [t.label for t in timings] == ["A", "B", "C"]
    assert [t.median for t in timings] == [2.0, 20.0, 5.0]  # medians by hand: a slow round does not count
    np.testing.assert_array_equal(timings[2].seconds, [5.0, 5.0, 100.0])
    assert timings[1].output == "output of B #3"  # the last round's results


@pytest.mark.parametrize(
    ("rounds", "labels", "message"),
    [(2, ["A"], "at least 3 rounds"), (3, ["A", "A"], "distinct labels"), (3, [], "at least one contender")],
)
def test_round_robin_refuses_too_few_rounds_and_ambiguous_contenders(rounds, labels, message):
    contenders = [Contender(label, solve_all=lambda: None, warm_up=lambda: None) for label in labels]
    with pytest.raises(ValueError, match=message):
        round_robin(contenders, rounds=rounds)


def test_a_missing_peer_is_skipped_with_one_line(capsys):
    assert _machine.optional_peer("no_such_peer_module_xyz", "no-such-peer") is None
    printed = capsys.readouterr().out
    assert printed.count("\n") == 1
    assert printed.startswith("skipping no-such-peer: cannot import no_such_peer_module_xyz")
    assert _machine.version("no-such-peer") == "no-such-peer not installed"
    assert _machine.optional_peer("json", "json") is sys.modules["json"]


def test_the_estimator_benchmark_runs_without_its_peers():
    """With PoseLib and pycolmap unimportable, every table still prints, their rows are left out, no traceback."""
    script = (
        "import runpy, sys; sys.modules['poselib'] = None; sys.modules['pycolmap'] = None; "
        "sys.argv = ['bench_estimators.py', '--trials', '25', '--rounds', '3']; "
        "runpy.run_path('bench_estimators.py', run_name='__main__')"
    )
    done = subprocess.run([sys.executable, "-c", script], cwd=BENCH, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert [line.split(":")[0] for line in lines if line.startswith("skipping")] == [
        "skipping poselib",
        "skipping pycolmap",
    ]
    assert "peers: poselib skipped, pycolmap skipped" in lines
    assert [line.split(":")[0] for line in lines if line.startswith("N = ")] == ["N = 4", "N = 48", "N = 3"]
    rows = [line for line in lines if line.startswith("| ") and not line.startswith("| method")]
    assert not any("PoseLib" in row or "pycolmap" in row for row in rows)
    assert sum(row.startswith("| cv2 IPPE loop |") for row in rows) == 2
    assert sum(row.startswith("| checkerpose church |") for row in rows) == 1


def test_the_determinism_verdict_names_the_target_and_the_worst_cost():
    import bench_render

    assert bench_render.DETERMINISM_TARGET_PERCENT == 15.0  # issue 10: the determinism fix costs < 15 %
    within = bench_render.determinism_verdict([3.2, 11.6])
    assert within == "determinism cost target < 15 % (CPU): measured +12 % at worst, within target"
    assert bench_render.determinism_verdict([4.0, 15.0]).endswith("measured +15 % at worst, OVER target")


def test_the_end_to_end_benchmark_reports_every_stage_per_method():
    """One row per render preset, detector and estimator (on the subsets it accepts), then the totals."""
    script = (
        "import runpy, sys; sys.argv = ['bench_e2e.py', '--items', '2', '--no-scaling']; "
        "runpy.run_path('bench_e2e.py', run_name='__main__')"
    )
    done = subprocess.run([sys.executable, "-c", script], cwd=BENCH, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("machine: ") and " cores, Python " in lines[0] and "; load " in lines[0]
    rows = [line.split(" | ") for line in lines if line.startswith("| ") and not line.startswith("| stage")]
    methods = [(row[0].lstrip("| "), row[1]) for row in rows]
    assert methods == [
        ("render", "render (small preset)"),
        ("detect", "classic"),
        ("detect", "sb"),
        ("detect", "skimage"),
        # the small preset's board of 9×8 squares: all (56 inner corners) and outer4 (4) go to every general
        # estimator, three (3) to the minimal ones; church takes exactly 3 points, church4 exactly 4
        ("estimate", "projective on all, outer4"),
        ("estimate", "projective_svd on all, outer4"),
        ("estimate", "perspective on all, outer4, three"),
        ("estimate", "church on three"),
        ("estimate", "church4 on outer4"),
        ("estimate", "cv_iterative on all, outer4"),
        ("estimate", "cv_ippe on all, outer4"),
        ("estimate", "cv_sqpnp on all, outer4, three"),
        ("estimate", "cv_epnp on all, outer4"),
        ("estimate", "cv_ap3p on all, outer4, three"),
        ("estimate", "ransac on all, outer4"),
        ("estimate", "cv_ransac on all, outer4"),
        ("detect", "all 3 detectors"),
        ("estimate", "all 12 estimators × subsets"),
        ("whole", "render + detect + estimate (sum of the stages)"),
    ]
    for row in rows:
        images_per_s, ms_per_image = float(row[2].replace(",", "")), float(row[3].rstrip(" |"))
        assert images_per_s > 0 and ms_per_image > 0


def test_the_realism_figures_redraw_from_the_committed_csv(tmp_path, capsys):
    import realism

    from checkerpose.eval.config import load, parse_dataset
    from checkerpose.eval.sweep import read_sweep_csv, set_key

    points = read_sweep_csv(BENCH.parent / "docs" / "realism" / "sweeps.csv")
    assert {p.key for p in points} == {key for key, *_ in realism.IMPAIRMENTS.values()}  # every impairment swept
    realism._sweeps_figure(points, list(realism.IMPAIRMENTS), tmp_path / "sweeps.png")
    assert (tmp_path / "sweeps.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    realism._table(points, list(realism.IMPAIRMENTS))
    assert capsys.readouterr().out.count("\n") == 2 + 2 * len({(p.key, p.value) for p in points})
    raw = load("dataset", "horn1999").raw
    for key, values, changes, shown in realism.IMPAIRMENTS.values():  # every swept config is a valid dataset
        base = realism._base(raw, changes)
        assert shown in values
        for value in values:
            parse_dataset(set_key(base, key, value))
