"""Which plant term makes which Table III entry: switch each off and rerun the protocol.

Each error term of ``PlantParams`` (gauge non-linearity, rotation coupling, hysteresis,
probe noise, gauge noise) is set to zero in turn with ``dataclasses.replace``, and Tables
II/III's protocol (``random_points``: N random points, open and closed loop, one probe
reading each) is run on the same seeds. A term's share of an entry is how much of the
baseline mean error disappears without it. What is left with every term off is what the
plant cannot switch off: the exact 3RRR geometry's own non-linearity and the dynamics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import paper
from sim.controller import LoopMode
from sim.experiments.random_points import DEFAULT_SETTLE_S, random_points
from sim.plant import PlantParams
from sim.types import POSE_FIELDS, FloatArray

LOOPS: tuple[LoopMode, ...] = ("open", "closed")


@dataclass(frozen=True)
class Term:
    """A plant term, how to switch it off, and whether it was sized to the paper."""

    name: str
    description: str
    off: dict[str, Any]
    sized_to: str  # what its value was chosen to reproduce ("" if nothing of the paper's)


TERMS: tuple[Term, ...] = (
    Term(
        "gauge_nonlinearity",
        "strain-gauge reading vs tip extension, a_i S (s² − ¾ s)",
        {"input_nonlinearity": (0.0, 0.0, 0.0)},
        "Table III open loop (x, y and part of γ)",
    ),
    Term(
        "rotation_coupling",
        "γ loses κ Σ l_i l_j / S² when limbs push together",
        {"rotation_coupling": 0.0},
        "Table III open loop γ",
    ),
    Term(
        "hysteresis",
        "Prandtl–Ishlinskii play operators in the PZT stack",
        {"hysteresis_weight": 0.0},
        "",
    ),
    Term(
        "probe_noise",
        "eddy-current pose noise per reading (25 nm, 12 nm, 0.14 µrad)",
        {"sensor_noise": (0.0, 0.0, 0.0)},
        "Table III closed loop (mean |N(0, σ)| = 0.8 σ)",
    ),
    Term("gauge_noise", "strain-gauge noise, 2 nm rms", {"strain_noise_um": 0.0}, ""),
)


def variants(base: PlantParams | None = None) -> dict[str, PlantParams]:
    """The baseline; each term off on its own ("no_*"); each term alone, every other one
    off ("only_*": the terms interact, so "without" and "alone" differ); all off."""
    p = base if base is not None else PlantParams()
    out = {"baseline": p}
    for t in TERMS:
        out[f"no_{t.name}"] = dataclasses.replace(p, **t.off)
    everything = {k: v for t in TERMS for k, v in t.off.items()}
    for t in TERMS:
        others = {k: v for k, v in everything.items() if k not in t.off}
        out[f"only_{t.name}"] = dataclasses.replace(p, **others)
    out["all_off"] = dataclasses.replace(p, **everything)
    return out


@dataclass(frozen=True)
class Table3:
    """Mean |error| over seeds, per loop, measured (one probe reading) and true: (2, 2, 3)."""

    errors: FloatArray  # [loop (open, closed), kind (measured, true), dof]

    def to_dict(self) -> dict[str, Any]:
        return {
            loop: {
                kind: dict(zip(POSE_FIELDS, (float(v) for v in self.errors[i, k]), strict=True))
                for k, kind in enumerate(("measured", "true"))
            }
            for i, loop in enumerate(LOOPS)
        }


def table3(
    params: PlantParams, seeds: Sequence[int], n: int = 11, settle_s: float = DEFAULT_SETTLE_S
) -> Table3:
    """Table III's protocol on ``params``, averaged over ``seeds``."""
    runs = []
    for seed in seeds:
        r = random_points(n, seed, LOOPS, params=params, settle_s=settle_s)
        runs.append([[r.loops[m].mean_abs_error, r.loops[m].mean_true_abs_error] for m in LOOPS])
    return Table3(np.mean(np.array(runs, dtype=np.float64), axis=0))


@dataclass(frozen=True)
class AblationResult:
    seeds: tuple[int, ...]
    n: int
    tables: dict[str, Table3]

    def shares(self) -> tuple[FloatArray, FloatArray]:
        """Per term, the share of each measured baseline entry (loop, DOF) that goes
        without it, and the share it makes alone; each (terms, 2, 3)."""
        base = self.tables["baseline"].errors[:, 0]
        floor = self.tables["all_off"].errors[:, 0]
        without = [base - self.tables[f"no_{t.name}"].errors[:, 0] for t in TERMS]
        alone = [self.tables[f"only_{t.name}"].errors[:, 0] - floor for t in TERMS]
        return np.array(without) / base, np.array(alone) / base

    def to_dict(self) -> dict[str, Any]:
        without, alone = self.shares()
        attribution = {
            loop: {
                dof: {
                    "term": TERMS[int(np.argmax(alone[:, i, d]))].name,
                    "alone": {t.name: float(alone[k, i, d]) for k, t in enumerate(TERMS)},
                    "without": {t.name: float(without[k, i, d]) for k, t in enumerate(TERMS)},
                }
                for d, dof in enumerate(POSE_FIELDS)
            }
            for i, loop in enumerate(LOOPS)
        }
        return {
            "seeds": list(self.seeds),
            "n": self.n,
            "terms": {
                t.name: {"description": t.description, "off": t.off, "sized_to": t.sized_to}
                for t in TERMS
            },
            "tables": {name: t.to_dict() for name, t in self.tables.items()},
            "attribution": attribution,
            "paper": paper.TABLE3_MEAN_ABS_ERROR,
        }


def ablation(seeds: Sequence[int] = (1, 2, 3, 4, 5), n: int = 11) -> AblationResult:
    """Table III for the baseline plant and every variant of ``variants``, same seeds."""
    if not seeds:
        raise ValueError("need at least one seed")
    tables = {name: table3(p, seeds, n) for name, p in variants().items()}
    return AblationResult(tuple(seeds), n, tables)
