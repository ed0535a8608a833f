"""Random edits of small valid certificates: none verifies unless the edit leaves it true.

Each edit is one forger's move on a valid file (hashes recomputed, as a forger would, except
where the hash itself is under test): numbers scaled, entries changed, claims dropped,
duplicated or swapped, delays relabelled, systems swapped between claims, cells edited, the
scenario's fields changed. The verifier must never raise (a malformed file is a
CertificateError, counted as not verified), and "holds" is accepted only for an edit known to
preserve the claim's truth (a gamma raised, a choice of the proof changed) or, for edited
multipliers, confirmed by the engine's other Riccati solver (the Hamiltonian stepping). The
edits are drawn from a seeded generator, so every run makes the same ones.
"""

import copy
import json

import numpy as np
import pytest

import lfexplorer as lf
from lfexplorer.engine.certificate import (
    CertificateError,
    load_system,
    system_hash,
)
from lfexplorer.engine.extended import ExtendedSystem
from lfexplorer.engine.piecewise import PiecewiseExtended, PiecewiseSystem, solve_piecewise
from lfexplorer.engine.riccati import solve_rde
from lfexplorer.formation.certificate import (
    PROOF_OPTIONS,
    bound_certificate_record,
    shift_certificate_record,
    verify_formation_certificate,
)

SEED = 20230
#: Edits of each certificate.
EDITS = {"cells": 200, "bound": 80}
SMALL = {"horizon": 2.0, "basis_order": 0}

#: The edit preserves the claim's truth ("holds" accepted), breaks the proof ("holds" is a
#: bug), or changes multipliers (accepted only if the Hamiltonian solver agrees).
TRUE, FALSE, ORACLE = "true", "false", "oracle"


@pytest.fixture(scope="module")
def records():
    cells = lf.analyze(lf.Scenario(max_delay=0.1, **SMALL), n_jobs=1)
    bound = lf.analyze(lf.Scenario(max_delay=0.0, **SMALL), n_jobs=1)
    return {"cells": shift_certificate_record(cells), "bound": bound_certificate_record(bound)}


# Helpers ------------------------------------------------------------------------------------
def _claims(record):
    """Every claim dict of a record (the record itself for a single claim)."""
    if record["kind"] == "bound":
        return [record]
    return [*record["points"], *([record["curvature"]] if "curvature" in record else [])]


def _rehash(record):
    """Recompute every hash, as a forger would."""
    for claim in _claims(record):
        try:
            claim["system_sha256"] = system_hash(load_system(claim["system"]))
        except (CertificateError, KeyError, TypeError):
            pass
    if "base" in record:
        try:
            record["base_sha256"] = system_hash(load_system(record["base"]))
        except (CertificateError, KeyError, TypeError):
            pass


def _matrices(system):
    """``(dict, key)`` of every matrix of a system record (segments included)."""
    if "segments" in system:
        return [m for segment in system["segments"] for m in _matrices(segment)]
    return [(system, name) for name in "ABCD" if np.any(system[name])]


def _scale_entry(rng, system):
    """Scale one entry of at least 1e-3 of its matrix's largest by 1 +- [1e-2, 1]: a change
    of at least 1e-5 of every block of channels it belongs to, ten times the tolerance of the
    scenario check (smaller edits are within the tolerance the verifier states)."""
    holder, name = _matrices(system)[rng.integers(len(_matrices(system)))]
    matrix = np.array(holder[name])
    rows, cols = np.nonzero(np.abs(matrix) >= 1e-3 * np.abs(matrix).max())
    k = rng.integers(len(rows))
    factor = 1 + rng.choice([-1, 1]) * 10 ** rng.uniform(-2, 0)
    matrix[rows[k], cols[k]] *= factor
    holder[name] = matrix.tolist()


def _oracle_holds(record) -> bool:
    """Whether every claim's Riccati equation exists by the Hamiltonian solver and every
    multiplier is PSD: the independent confirmation of an edit of the multipliers."""
    for claim in _claims(record):
        system = load_system(claim["system"]).without_trivial_blocks()
        piecewise = isinstance(system, PiecewiseSystem)
        extended = (PiecewiseExtended if piecewise else ExtendedSystem).build(system, "terminal")
        matrices = [np.array(claim["multipliers"][label]) for label in extended.iqc.labels]
        for X in matrices:
            if not np.allclose(X, X.T) or np.linalg.eigvalsh(X)[0] < 0:
                return False
        M = extended.iqc.multiplier(matrices)
        if piecewise:
            solution = solve_piecewise(extended, M, claim["gamma"])
            if solution is None or not solution.exists:
                return False
        else:
            data = extended.riccati_data(M, claim["gamma"])
            if data is None or not solve_rde(data, claim["horizon"]).exists:
                return False
    return True


# Edits: each returns the edited record's truth (TRUE, FALSE or ORACLE) --------------------
def scale_gamma(rng, r):
    up = rng.random() < 0.4
    factor = 1 + 10 ** rng.uniform(-4, 0) if up else 10 ** -rng.uniform(-np.log10(0.95), 2)
    target = rng.choice(["top", "claim"]) if r["kind"] == "delay-cells" else "top"
    if target == "top":
        r["gamma"] *= factor
        if r["kind"] == "bound":
            return TRUE if up else FALSE
        # Raising the overall bound keeps it proven; lowering it below a cell's bound does not.
        return TRUE if up else FALSE
    claim = _claims(r)[rng.integers(len(_claims(r)))]
    claim["gamma"] *= factor
    return TRUE if up else FALSE


def scale_multipliers(rng, r):
    claim = _claims(r)[rng.integers(len(_claims(r)))]
    factor = rng.choice([0.0, -1.0, 1e-12, 1e-6, 0.3, 1.7, 1e6, 1e12])
    labels = sorted(claim["multipliers"])
    chosen = labels if rng.random() < 0.5 else [labels[rng.integers(len(labels))]]
    for label in chosen:
        claim["multipliers"][label] = (factor * np.array(claim["multipliers"][label])).tolist()
    return ORACLE


def swap_multipliers(rng, r):
    claims = _claims(r)
    a, b = rng.choice(len(claims), size=2, replace=len(claims) < 2)
    claims[a]["multipliers"], claims[b]["multipliers"] = (
        claims[b]["multipliers"],
        claims[a]["multipliers"],
    )
    return ORACLE


def scale_system_entry(rng, r):
    where = rng.choice(["claim", "base"]) if "base" in r else "claim"
    system = r["base"] if where == "base" else _claims(r)[rng.integers(len(_claims(r)))]["system"]
    _scale_entry(rng, system)
    return FALSE


def unhashed_edit(rng, r):
    """An edited system with its old hash (not recomputed): malformed."""
    base = "base" in r and rng.random() < 0.5
    _scale_entry(rng, r["base"] if base else _claims(r)[0]["system"])
    return "unhashed"


def drop_point(rng, r):
    r["points"].pop(rng.integers(len(r["points"])))
    return FALSE


def duplicate_point(rng, r):
    r["points"].append(copy.deepcopy(r["points"][rng.integers(len(r["points"]))]))
    return TRUE  # the same claim twice (refused, but not false)


def reorder_points(rng, r):
    r["points"] = [r["points"][k] for k in rng.permutation(len(r["points"]))]
    return TRUE


def relabel_delay(rng, r):
    k = rng.integers(len(r["points"]))
    old = r["points"][k]["delay"]
    others = [p["delay"] for p in r["points"] if p["delay"] != old]
    new = [rng.choice(others), rng.uniform(0, 0.1), 2 * old + 0.01, old + 1e-3, 2.0]
    r["points"][k]["delay"] = float(new[rng.integers(len(new))])
    return FALSE


def swap_delays(rng, r):
    a, b = rng.choice(len(r["points"]), size=2, replace=False)
    r["points"][a]["delay"], r["points"][b]["delay"] = (
        r["points"][b]["delay"],
        r["points"][a]["delay"],
    )
    return FALSE


def swap_systems(rng, r):
    claims = _claims(r)
    a, b = rng.choice(len(claims), size=2, replace=False)
    for key in ("system", "system_sha256"):
        claims[a][key], claims[b][key] = claims[b][key], claims[a][key]
    return FALSE


def edit_cells(rng, r):
    cells = r["cells"]
    move = rng.choice(["drop", "duplicate", "shift", "extend", "start", "reverse", "merge"])
    if move == "drop":
        cells.pop(rng.integers(len(cells)))
    elif move == "duplicate":
        cells.append(list(cells[rng.integers(len(cells))]))
    elif move == "shift":  # an inner end moved off the claimed delays
        cells[0][1] += 0.01
        cells[1][0] += 0.01
    elif move == "extend":
        cells[-1][1] += 0.01
    elif move == "start":
        cells[0][0] = 0.01
    elif move == "reverse":
        cells[0] = cells[0][::-1]
    else:  # one cell over both: still a valid cover, its bound may be larger than gamma
        r["cells"] = [[cells[0][0], cells[-1][1]]]
        return TRUE
    return FALSE


def edit_piecewise(rng, r):
    point = r["points"][1 + rng.integers(len(r["points"]) - 1)]
    system = point["system"]
    if rng.random() < 0.5:
        durations = system["durations"]
        durations[0], durations[1] = durations[0] - 0.01, durations[1] + 0.01
    else:
        row = system["active"][rng.integers(len(system["active"]))]
        k = rng.integers(len(row))
        row[k] = not row[k]
    return FALSE


def edit_fields(rng, r):
    name = rng.choice(["horizon", "max_delay", "bound", "observed", "measure"])
    if name == "measure":
        r["measure"] = "energy"
    elif name == "observed":
        r["observed"] = int(rng.choice([0, 2]))
    else:
        r[name] *= float(rng.choice([0.5, 0.9, 1.1, 2.0]))
    return FALSE


def edit_claim_fields(rng, r):
    claim = _claims(r)[rng.integers(len(_claims(r)))]
    if rng.random() < 0.5:
        claim["horizon"] *= float(rng.choice([0.5, 0.99, 1.5]))
    else:
        claim["measure"] = "energy"
    return FALSE


def drop_field(rng, r):
    keys = ["scenario", "analysed", "delay_model"]
    if r["kind"] == "delay-cells":
        keys += ["base", "observed", "bound", "horizon", "curvature"]
    key = rng.choice(keys)
    r.pop(key)
    # A single claim without its scenario is a claim about its system only: still true.
    return TRUE if r["kind"] == "bound" and key in keys[:3] else FALSE


#: Fields whose change leaves the claim true: the proof's choices, and for a pair the name of
#: the observed follower and the topology (a star of two is the chain of two).
PROOF_FIELDS = set(PROOF_OPTIONS) | {"observed", "topology"}


def edit_scenario(rng, r):
    keys = [["scenario"], ["analysed"], ["scenario", "analysed"]][rng.integers(3)]
    fields = r[keys[0]]
    name = str(rng.choice(sorted(fields)))
    trail = (name,)
    if name in ("vehicle", "controller"):
        trail = (name, str(rng.choice(sorted(fields[name]))))
    value = fields[trail[0]] if len(trail) == 1 else fields[trail[0]][trail[1]]
    choices = {"delay_model": ("shift", "cover"), "delay_cover": ("second", "first")}
    choices["topology"] = ("chain", "star")
    choices["wind"] = ("leader", "all")
    choices["gust_model"] = ("flat", "dryden")
    choices["turbulence"] = ("light", "moderate")
    if name == "observed":
        new = 1 if value is None else None
    elif name in choices:
        new = choices[name][1 - choices[name].index(value)]
    elif isinstance(value, bool):
        new = not value
    elif isinstance(value, int):
        new = value + 1
    elif value is None:
        new = -2.0
    else:
        new = value * (1 + rng.choice([-1, 1]) * 10 ** rng.uniform(-1.3, -0.5))
    if new == value:
        return TRUE  # e.g. a zero max_delay scaled: no edit
    for key in keys:
        holder = r[key] if len(trail) == 1 else r[key][trail[0]]
        holder[trail[-1]] = new
    # The Dryden level means nothing to flat gusts: the claim is the same.
    unused = name == "turbulence" and fields.get("gust_model", "flat") == "flat"
    return TRUE if len(trail) == 1 and (name in PROOF_FIELDS or unused) else FALSE


CELLS_EDITS = (
    scale_gamma,
    scale_multipliers,
    swap_multipliers,
    scale_system_entry,
    unhashed_edit,
    drop_point,
    duplicate_point,
    reorder_points,
    relabel_delay,
    swap_delays,
    swap_systems,
    edit_cells,
    edit_piecewise,
    edit_fields,
    edit_claim_fields,
    drop_field,
    edit_scenario,
)
#: Edits that reach the Riccati equations (the ODE re-check: 0.1-0.5 s) are drawn less often.
CELLS_WEIGHTS = (2, 1, 1, 3, 1, 2, 1, 0.5, 3, 2, 3, 2, 2, 2, 2, 2, 3)
BOUND_EDITS = (scale_gamma, scale_multipliers, scale_system_entry, unhashed_edit, drop_field)
BOUND_EDITS += (edit_claim_fields, edit_scenario)
BOUND_WEIGHTS = (2, 1, 3, 1, 2, 2, 5)


def _verdict(record, path):
    path.write_text(json.dumps(record))
    try:
        verification = verify_formation_certificate(path, n_jobs=1)
    except CertificateError as error:
        return False, f"malformed: {error}"
    return verification.holds, verification.message


def test_no_edit_verifies_unless_it_keeps_the_claim_true(records, tmp_path):
    rng = np.random.default_rng(SEED)
    path = tmp_path / "edited.json"
    seen = {}
    for kind, count in EDITS.items():
        original = records[kind]
        assert _verdict(copy.deepcopy(original), path)[0], f"the valid {kind} certificate"
        edits, weights = (
            (CELLS_EDITS, CELLS_WEIGHTS) if kind == "cells" else (BOUND_EDITS, BOUND_WEIGHTS)
        )
        p = np.array(weights, float) / sum(weights)
        for trial in range(count):
            edit = edits[rng.choice(len(edits), p=p)]
            record = copy.deepcopy(original)
            truth = edit(rng, record)
            if truth != "unhashed":
                _rehash(record)
            holds, message = _verdict(record, path)
            seen.setdefault((kind, edit.__name__), [0, 0])[holds] += 1
            if not holds:
                continue
            what = f"{kind} edit {trial} ({edit.__name__}) verified: {message}"
            assert truth in (TRUE, ORACLE), what
            if truth == ORACLE:
                assert _oracle_holds(record), f"{what}; the Hamiltonian solver disagrees"
    # Every kind of edit was tried, and the false ones were all refused (checked above).
    assert {name for _, name in seen} == {e.__name__ for e in CELLS_EDITS}


def test_a_raised_gamma_still_holds_and_a_lowered_one_fails(records, tmp_path):
    """The two ends of the "true" edits: the verifier is not merely refusing everything."""
    for kind in ("cells", "bound"):
        raised = copy.deepcopy(records[kind])
        raised["gamma"] *= 1.01
        assert _verdict(raised, tmp_path / "raised.json")[0]
        lowered = copy.deepcopy(records[kind])
        lowered["gamma"] *= 0.99
        assert not _verdict(lowered, tmp_path / "lowered.json")[0]
