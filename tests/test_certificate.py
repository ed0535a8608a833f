"""Certificate files: they round-trip, tampering is caught, other systems are refused."""

import json

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer.cli import main
from lfexplorer.engine.certificate import (
    CertificateError,
    Verdict,
    claim_record,
    delay_cells_record,
    load_certificate,
    save_record,
    verify_certificate,
)
from lfexplorer.engine.examples import actuator_delay_loop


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


@pytest.fixture(scope="module")
def cells_record(result):
    """A small "delay-cells" certificate: delay 0 time-invariant, delay 0.1 piecewise."""
    system = result.system
    piecewise = lf.PiecewiseSystem([system, system], [4.5, 0.5])
    later = lf.worst_case_gain(piecewise, 5.0, initial_multipliers=result.multipliers)
    kappa = result.gamma  # any certified bound serves as the curvature claim here
    bound = max(result.gamma, later.gamma) + 0.1**2 / 8 * kappa
    return delay_cells_record(
        bound,
        [
            (0.0, claim_record(system, result.multipliers, result.gamma, 5.0, "terminal")),
            (0.1, claim_record(piecewise, later.multipliers, later.gamma, 5.0, "terminal")),
        ],
        claim_record(system, result.multipliers, kappa, 5.0, "terminal"),
        [(0.0, 0.1)],
        0.1,
    )


def test_delay_cells_certificate_holds_and_checks_the_cells(cells_record, tmp_path):
    path = save_record(cells_record, tmp_path / "cells.json")
    verification = verify_certificate(path)
    assert verification.verdict is Verdict.HOLDS, verification.message
    assert "cells cover [0, 0.1] s" in verification.message
    # A bound below what the cells give: the arithmetic fails.
    lowered = _edited(path, lambda r: r.update(gamma=r["gamma"] * 0.999))
    assert "is bounded by" in verify_certificate(lowered).message
    # A fixed delay's gamma edited down: its own claim fails.
    point = _edited(path, lambda r: r["points"][1].update(gamma=0.8 * r["points"][1]["gamma"]))
    failed = verify_certificate(point)
    assert (
        failed.verdict is Verdict.FAILS and "piecewise Riccati equation escapes" in failed.message
    )
    # Cells that stop short of max_delay.
    short = _edited(path, lambda r: r.update(max_delay=0.2))
    assert "do not cover" in verify_certificate(short).message
    assert main(["verify", str(short)]) == 3


def test_the_paper_bound_writes_every_claim(paper_analysis, tmp_path):
    path = paper_analysis.save_certificate(tmp_path / "paper.json")
    record = json.loads(path.read_text())
    assert record["kind"] == "delay-cells"
    assert [p["delay"] for p in record["points"]] == [p.delay for p in paper_analysis.cover.points]
    assert record["gamma"] == paper_analysis.gamma
    assert record["curvature"]["gamma"] == paper_analysis.cover.curvature
    assert len(record["cells"]) == len(paper_analysis.cells)
    assert "segments" in record["points"][1]["system"]  # a piecewise claim
    # Structure and hashes are checked on loading (the ODE re-check of all five fixed delays
    # takes minutes: benchmarks/bench_optimality.py times it).
    certificate = load_certificate(path)
    assert len(certificate.claims) == len(record["points"]) + 1
