"""Certificate files: they round-trip, tampering is caught, other systems are refused."""

import json
import re

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer.cli import main
from lfexplorer.engine.certificate import (
    CertificateError,
    claim_record,
    load_certificate,
    save_record,
)
from lfexplorer.engine.examples import actuator_delay_loop
from lfexplorer.engine.verification import Verdict, verify_certificate
from lfexplorer.formation.certificate import (
    formation_consistency,
    shift_certificate_record,
    verify_formation_certificate,
)


@pytest.fixture(scope="module")
def result():
    return lf.worst_case_gain(actuator_delay_loop(), 5.0, starts=1, n_jobs=1)


@pytest.fixture
def certificate(result, tmp_path):
    return result.save_certificate(tmp_path / "bound.json")


def _edited(path, change):
    record = json.loads(path.read_text())
    change(record)
    edited = path.with_name("edited.json")
    edited.write_text(json.dumps(record))
    return edited


def test_round_trip_holds_and_records_the_claim(result, certificate):
    record = json.loads(certificate.read_text())
    assert record["gamma"] == result.gamma
    assert record["horizon"] == 5.0 and record["measure"] == "terminal"
    assert set(record["multipliers"]) == set(result.multipliers)
    assert {"lfexplorer", "numpy", "scipy", "python"} <= set(record["versions"])
    verification = verify_certificate(certificate)
    assert verification.verdict is Verdict.HOLDS, verification.message
    assert verification.margin > 0
    assert main(["verify", str(certificate)]) == 0


def test_a_lowered_gamma_fails(certificate):
    edited = _edited(certificate, lambda r: r.update(gamma=0.9 * r["gamma"]))
    verification = verify_certificate(edited)
    assert verification.verdict is Verdict.FAILS
    assert "does not hold" in verification.message
    assert main(["verify", str(edited)]) == 3


def test_a_re_check_that_does_not_fit_in_memory_says_so(certificate, monkeypatch):
    """Where LSODA's dense Jacobians would not fit into the memory available (a long chain's
    certificate), the re-check says what it needs instead of exhausting the machine, and the
    claim is not accepted."""
    from lfexplorer.engine import riccati

    monkeypatch.setattr(riccati, "_available_memory", lambda: 1000)
    verification = verify_certificate(certificate)
    assert verification.verdict is Verdict.FAILS
    assert "cannot be re-checked" in verification.message
    assert re.search(r"needs about [\d.]+ [MG]B for LSODA's dense Jacobians", verification.message)


def test_a_tampered_multiplier_fails(certificate):
    def flip(record):
        label = sorted(record["multipliers"])[0]
        record["multipliers"][label] = (-np.array(record["multipliers"][label])).tolist()

    assert main(["verify", str(_edited(certificate, flip))]) == 3

    def shrink(record):  # still PSD, but far from the optimum: the RDE escapes at gamma
        for label, X in record["multipliers"].items():
            record["multipliers"][label] = (1e-4 * np.array(X)).tolist()

    assert verify_certificate(_edited(certificate, shrink)).verdict is Verdict.FAILS


def test_another_system_is_refused(certificate):
    verification = verify_certificate(certificate, system=actuator_delay_loop(bound=0.25))
    assert verification.verdict is Verdict.REFUSED
    assert "another system" in verification.message
    # Matrices edited in the file no longer match their hash: refused as malformed.
    edited = _edited(certificate, lambda r: r["system"]["A"][0].__setitem__(0, 0.5))
    with pytest.raises(CertificateError, match="system_sha256"):
        verify_certificate(edited)
    assert main(["verify", str(edited)]) == 2


@pytest.mark.parametrize(
    ("change", "named"),
    [
        (lambda r: r.pop("gamma"), "gamma"),
        (lambda r: r.update(horizon=-1), "horizon"),
        (lambda r: r.update(measure="peak"), "measure"),
        (lambda r: r.update(format="other/2"), "format"),
        (lambda r: r["system"].pop("B"), "system.B"),
        (lambda r: r.update(multipliers={"x": [[1.0]]}), "labels"),
    ],
)
def test_malformed_files_name_the_field(certificate, change, named, capsys):
    edited = _edited(certificate, change)
    with pytest.raises(CertificateError, match=named):
        verify_certificate(edited)
    assert main(["verify", str(edited)]) == 2
    assert named in capsys.readouterr().err


def test_not_json_and_missing_files(tmp_path, capsys):
    junk = tmp_path / "junk.json"
    junk.write_text("{not json")
    assert main(["verify", str(junk)]) == 2
    assert main(["verify", str(tmp_path / "missing.json")]) == 2
    assert "no certificate file" in capsys.readouterr().err


#: The smallest scenario on the delay-cells path: a pair, T = 2 s, tau_max = 0.1 s, static
#: IQC multipliers (36 states; analysed in about 3 s, every claim re-checked in 0.5 s).
SMALL = {"horizon": 2.0, "max_delay": 0.1, "basis_order": 0}


@pytest.fixture(scope="module")
def small_analysis():
    return lf.analyze(lf.Scenario(**SMALL), n_jobs=1)


@pytest.fixture(scope="module")
def cells_record(small_analysis):
    """A real "delay-cells" record: delay 0 time-invariant, 0.05 and 0.1 s frozen."""
    return shift_certificate_record(small_analysis)


@pytest.fixture
def cells_path(cells_record, tmp_path):
    return save_record(cells_record, tmp_path / "cells.json")


def test_delay_cells_certificate_holds_and_checks_the_cells(cells_record, cells_path):
    record = cells_record
    assert record["observed"] == 1 and record["bound"] == 0.2 and record["horizon"] == 2.0
    assert record["scenario"]["max_delay"] == 0.1 and record["delay_model"] == "shift"
    assert [p["delay"] for p in record["points"]] == [0.0, 0.05, 0.1]
    assert record["points"][1]["system"]["durations"] == [1.95, 0.05]  # frozen for 0.05 s
    path = cells_path
    verification = verify_formation_certificate(path, n_jobs=1)
    assert verification.verdict is Verdict.HOLDS, verification.message
    assert "cells cover [0, 0.1] s" in verification.message
    assert "re-linearization matches" in verification.message
    assert main(["verify", str(path)]) == 0
    # A bound below what the cells give: the arithmetic fails.
    lowered = _edited(path, lambda r: r.update(gamma=r["gamma"] * 0.999))
    assert "is bounded by" in verify_formation_certificate(lowered, n_jobs=1).message
    # A fixed delay's gamma edited down: its own claim fails.
    point = _edited(path, lambda r: r["points"][1].update(gamma=0.8 * r["points"][1]["gamma"]))
    failed = verify_formation_certificate(point, n_jobs=1)
    assert (
        failed.verdict is Verdict.FAILS and "piecewise Riccati equation escapes" in failed.message
    )
    # Cells that stop short of max_delay.
    short = _edited(path, lambda r: r.update(max_delay=0.2))
    assert "do not cover" in verify_formation_certificate(short, n_jobs=1).message
    assert main(["verify", str(short)]) == 3


def test_a_broken_process_pool_does_not_decide_the_verdict(cells_path, monkeypatch):
    """Workers that cannot start or die (here: every future of the pool raises
    BrokenProcessPool) leave the claims to this process: the verdict is the same."""
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    from lfexplorer.engine import verification as engine_certificate

    class BrokenPool:
        def __init__(self, **_):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *_):
            return False

        def submit(self, *_):
            future = Future()
            future.set_exception(BrokenProcessPool("a worker died"))
            return future

        def shutdown(self, **_):
            pass

    monkeypatch.setattr(engine_certificate, "ProcessPoolExecutor", BrokenPool)
    verification = verify_formation_certificate(cells_path, n_jobs=2)
    assert verification.verdict is Verdict.HOLDS, verification.message


def test_cells_evaluated_again_with_the_worst_delays_optimum_are_certified(monkeypatch, tmp_path):
    """When the formation's gap is not proven and the optimizer at the worst delay finds
    better multipliers, the cells are evaluated again with them; the certificate then claims
    every delay but 0 with those multipliers, and it holds. (The first cells here start from
    multipliers scaled by 3, without polish and without the optimizer at the longest delay,
    so that the optimum after them is clearly better.)"""
    import sys

    module = sys.modules["lfexplorer.formation.shifted_bound"]
    original, calls = module.cover_delays, []

    def first_worse(shifted, max_delay, multipliers, *args, **kwargs):
        if not calls:
            multipliers = [3.0 * X for X in multipliers]
            kwargs["polish"] = False
            kwargs.pop("optimize_longest")
        calls.append(1)
        return original(shifted, max_delay, multipliers, *args, **kwargs)

    monkeypatch.setattr(module, "cover_delays", first_worse)
    analysis = lf.analyze(lf.Scenario(**SMALL), n_jobs=1, optimality=1e-4)
    optimum = analysis.worst_delay_optimum
    assert len(calls) == 2
    assert analysis.cover.multipliers is not None
    pairs = zip(analysis.cover.multipliers, optimum.matrices, strict=True)
    assert all(np.array_equal(X, Y) for X, Y in pairs)
    assert analysis.cover.worst_point.bound <= optimum.gamma * (1 + 1e-3)
    path = analysis.save_certificate(tmp_path / "again.json")
    record = json.loads(path.read_text())
    later = record["points"][-1]["multipliers"]
    assert np.allclose(list(later.values())[0], optimum.matrices[0])
    verification = verify_formation_certificate(path, n_jobs=1)
    assert verification.verdict is Verdict.HOLDS, verification.message


def test_the_optimizer_at_the_longest_delay_runs_before_the_other_delays(monkeypatch, tmp_path):
    """The cells are evaluated once: the optimizer runs at the longest delay (where the bound
    is largest) before the other delays, which are evaluated with its multipliers; the
    certificate claims them with those, and it holds."""
    import sys

    module = sys.modules["lfexplorer.formation.shifted_bound"]
    original, calls = module.cover_delays, []

    def counted(*args, **kwargs):
        calls.append(kwargs.get("optimize_longest"))
        return original(*args, **kwargs)

    monkeypatch.setattr(module, "cover_delays", counted)
    analysis = lf.analyze(lf.Scenario(**SMALL), n_jobs=1, optimality=1e-4)
    optimum = analysis.worst_delay_optimum
    assert len(calls) == 1 and calls[0] is not None
    assert analysis.cover.worst_point.delay == analysis.cover.cells[-1].high
    assert analysis.cover.multipliers is not None
    pairs = zip(analysis.cover.multipliers, optimum.matrices, strict=True)
    assert all(np.array_equal(X, Y) for X, Y in pairs)
    assert analysis.cover.worst_point.bound == optimum.gamma
    path = analysis.save_certificate(tmp_path / "longest.json")
    verification = verify_formation_certificate(path, n_jobs=1)
    assert verification.verdict is Verdict.HOLDS, verification.message


def test_the_engine_alone_refuses_delay_cells(cells_path):
    verification = verify_certificate(cells_path)
    assert verification.verdict is Verdict.REFUSED
    assert "verify_formation_certificate" in verification.message


def _claim_of(system, multipliers, gamma, horizon=2.0):
    return claim_record(system, multipliers, gamma, horizon, "terminal")


def _forged(record, points, curvature, cells, max_delay):
    """``record`` with its claims replaced (the base and the scenario kept)."""
    at = {d: claim["gamma"] for d, claim in points}
    gamma = max(max(at[a], at[b]) + (b - a) ** 2 / 8 * curvature["gamma"] for a, b in cells)
    forged = dict(record)
    forged.update(
        points=[{**claim, "delay": float(d)} for d, claim in points],
        curvature=curvature,
        cells=[list(c) for c in cells],
        max_delay=max_delay,
        gamma=gamma,
    )
    return forged


def _no_consistency(_certificate):
    return None


def test_the_forged_certificate_of_issue_23_does_not_verify(small_analysis, cells_record, tmp_path):
    """One valid time-invariant claim relabelled as a fixed delay, a curvature claim on a
    copy of the system with e scaled by 1e-6, one cell: every claim holds on its own (the
    engine's generic checks pass it), but they are not the claims the method needs."""
    undelayed = small_analysis.undelayed
    base, multipliers, gamma0 = undelayed.system, undelayed.multipliers, undelayed.gamma
    C = base.C.copy()
    C[base.n_v :] *= 1e-6
    tiny = lf.UncertainSystem(base.A, base.B, C, base.D, blocks=base.blocks)
    # The dissipation inequality scaled by 1e-12: e by 1e-6, gamma by 1e-6, M by 1e-12.
    small = {label: 1e-12 * X for label, X in multipliers.items()}
    curvature = _claim_of(tiny, small, 1e-6 * gamma0 * (1 + 1e-6))
    point = _claim_of(base, multipliers, gamma0)
    # As in the issue: the undelayed claim relabelled as the delay tau_max, one cell.
    forged = _forged(cells_record, [(0.0, point), (0.1, point)], curvature, [(0.0, 0.1)], 0.1)
    path = save_record(forged, tmp_path / "forged.json")
    assert verify_certificate(path, consistency=_no_consistency, n_jobs=1).holds
    verification = verify_formation_certificate(path, n_jobs=1)
    assert verification.verdict is Verdict.FAILS
    assert "points[1]'s system (delay 0.1 s) is not the base system frozen" in verification.message
    assert main(["verify", str(path)]) == 3
    # With the delay 2 s of the issue: not the scenario's tau_max.
    issue = _forged(cells_record, [(0.0, point), (2.0, point)], curvature, [(0.0, 2.0)], 2.0)
    message = verify_formation_certificate(save_record(issue, tmp_path / "i.json")).message
    assert "max_delay is 2.0, the scenario's is 0.1" in message
    # The fixed delays right, the curvature forged.
    points = [(p["delay"], p) for p in cells_record["points"]]
    cells = cells_record["cells"]
    kappa = _forged(cells_record, points, curvature, cells, 0.1)
    message = verify_formation_certificate(save_record(kappa, tmp_path / "k.json")).message
    assert "the curvature claim's system is not the base system with output C_m A^2" in message
    # Without the base and the scenario, as the issue's file was: malformed (exit 2).
    bare = {k: v for k, v in forged.items() if k not in ("base", "base_sha256", "scenario")}
    bare_path = save_record(bare, tmp_path / "bare.json")
    with pytest.raises(CertificateError, match="scenario"):
        verify_formation_certificate(bare_path)
    assert main(["verify", str(bare_path)]) == 2


def test_the_old_fixture_without_freezing_is_refused(small_analysis, cells_record, tmp_path):
    """The suite's former fixture: a "delay 0.05" claim on the undelayed system split into
    durations [1.95, 0.05], nothing frozen. Its Riccati claim holds (it is the undelayed
    system), but it is not the formation at that delay."""
    undelayed = small_analysis.undelayed
    base = undelayed.system
    split = lf.PiecewiseSystem([base, base], [1.95, 0.05])
    points = [(p["delay"], p) for p in cells_record["points"]]
    points[1] = (0.05, _claim_of(split, undelayed.multipliers, points[1][1]["gamma"]))
    record = _forged(cells_record, points, cells_record["curvature"], cells_record["cells"], 0.1)
    record["gamma"] = cells_record["gamma"]
    path = save_record(record, tmp_path / "split.json")
    assert verify_certificate(path, consistency=_no_consistency, n_jobs=1).holds
    verification = verify_formation_certificate(path, n_jobs=1)
    assert verification.verdict is Verdict.FAILS
    assert "points[1]'s system (delay 0.05 s), segment 1, is not the base system frozen" in (
        verification.message
    )


def test_multipliers_scaled_by_1e12_fail_without_a_traceback(cells_path, capsys):
    def scale(record):
        for claim in [*record["points"], record["curvature"]]:
            for label, X in claim["multipliers"].items():
                claim["multipliers"][label] = (1e12 * np.array(X)).tolist()

    edited = _edited(cells_path, scale)
    verification = verify_formation_certificate(edited, n_jobs=1)
    assert verification.verdict is Verdict.FAILS
    assert "cannot be re-checked numerically" in verification.message
    assert main(["verify", "--json", str(edited)]) == 3
    assert json.loads(capsys.readouterr().out)["verdict"] == "fails"


@pytest.fixture(scope="module")
def undelayed_analysis():
    """A scenario without delay: one time-invariant claim, with the scenario's fields."""
    return lf.analyze(lf.Scenario(**{**SMALL, "max_delay": 0.0}), n_jobs=1)


def test_a_single_claim_of_a_scenario_is_checked_against_it(undelayed_analysis, tmp_path):
    path = undelayed_analysis.save_certificate(tmp_path / "bound.json")
    record = json.loads(path.read_text())
    assert record["kind"] == "bound" and record["analysed"]["max_delay"] == 0.0
    verification = verify_formation_certificate(path, n_jobs=1)
    assert verification.holds, verification.message
    assert "re-linearization matches within 1e-06" in verification.message

    def faster(r):  # the claim is about another scenario than the one named
        for key in ("scenario", "analysed"):
            r[key]["speed"] = 11.0

    message = verify_formation_certificate(_edited(path, faster)).message
    assert "is not the scenario's undelayed linearization: its A differs by" in message

    def delayed(r):
        for key in ("scenario", "analysed"):
            r[key]["max_delay"] = 0.05

    message = verify_formation_certificate(_edited(path, delayed)).message
    assert "proves nothing about link delays in [0, 0.05] s" in message
    # Without the scenario it is a claim about its system only, and says so.
    bare = _edited(path, lambda r: [r.pop(k) for k in ("scenario", "analysed", "delay_model")])
    verification = verify_formation_certificate(bare, n_jobs=1)
    assert verification.holds and "names no scenario" in verification.message
    # A scenario the model rejects: malformed.
    bad = _edited(path, lambda r: r["scenario"].update(bound=1.5))
    with pytest.raises(CertificateError, match="scenario is not a valid scenario: bound"):
        verify_formation_certificate(bad)
    assert main(["verify", str(bad)]) == 2


def test_verify_help_documents_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        lf_cli_parser().parse_args(["verify", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "Exit 0: the claim holds; 3: it does not" in text
    assert "2: the file is malformed" in text


def lf_cli_parser():
    from lfexplorer.cli import build_parser

    return build_parser()


def test_the_paper_bound_writes_every_claim(paper_analysis, tmp_path):
    path = paper_analysis.save_certificate(tmp_path / "paper.json")
    record = json.loads(path.read_text())
    assert record["kind"] == "delay-cells"
    assert [p["delay"] for p in record["points"]] == [p.delay for p in paper_analysis.cover.points]
    assert record["gamma"] == paper_analysis.gamma
    assert record["curvature"]["gamma"] == paper_analysis.cover.curvature
    assert len(record["cells"]) == len(paper_analysis.cells)
    assert "segments" in record["points"][1]["system"]  # a piecewise claim
    # Structure and hashes are checked on loading, the claims against the base and the
    # scenario without solving a Riccati equation (the ODE re-check of all five fixed delays
    # takes minutes: benchmarks/bench_optimality.py times it).
    certificate = load_certificate(path)
    assert len(certificate.claims) == len(record["points"]) + 1
    assert formation_consistency(certificate) is None


@pytest.mark.slow
@pytest.mark.xdist_group("cover-analysis")  # one worker computes paper_cover_analysis
def test_the_cover_bound_names_its_scenario(paper_cover_analysis, tmp_path):
    path = paper_cover_analysis.save_certificate(tmp_path / "cover.json")
    certificate = load_certificate(path)
    assert certificate.kind == "bound" and certificate.record["delay_model"] == "cover"
    assert formation_consistency(certificate) is None  # the re-linearization matches
    record = json.loads(path.read_text())
    record["scenario"]["k_v"] = record["analysed"]["k_v"] = 0.6
    edited = save_record(record, tmp_path / "edited.json")
    assert "not the scenario's linearization" in formation_consistency(load_certificate(edited))
