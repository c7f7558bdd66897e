"""How much energy a robot may still spend: the one place that turns a state of charge into Wh.

The numbers come from the DFN discharge of docs/battery.md: a full pack delivers about 9.39 Wh at
the nominal current before its terminal voltage hits cut-off, and cut-off comes with about 9 % of
the charge still in the cells (the 4C overpotentials leave it there). So the energy left above
cut-off is taken as linear in the state of charge between that 9 % and 100 %. A plan may spend this
minus a safety margin, which absorbs the planning model's error and the detours a robot makes
around obstacles; a robot whose journey needs more is stranded.
"""

from __future__ import annotations

import json
from functools import cache

from allocator.energy import FITTED_PATH, EnergyModel

#: Wh the pack delivers from 100 % state of charge to cut-off (DFN at the nominal current).
PACK_WH = 9.39
#: State of charge left when the terminal voltage reaches cut-off under the nominal load.
CUTOFF_SOC = 0.092
#: Wh kept in reserve on every plan: 2 % of a full pack, about 18 s at the nominal 37 W.
SAFETY_MARGIN_WH = 0.02 * PACK_WH


def usable_wh(soc: float) -> float:
    """Energy (Wh) the pack can still deliver before cut-off at state of charge `soc`."""
    return PACK_WH * max(0.0, soc - CUTOFF_SOC) / (1.0 - CUTOFF_SOC)


def budget_wh(soc: float, margin_wh: float = SAFETY_MARGIN_WH) -> float:
    """Energy (Wh) a plan may spend for a robot at `soc`: usable energy minus the safety margin."""
    return usable_wh(soc) - margin_wh


@cache
def _paper_wh_per_unit() -> float:
    if not FITTED_PATH.exists():
        raise FileNotFoundError(f"{FITTED_PATH} is missing: run `dream bench energy` to fit the models")
    return float(json.loads(FITTED_PATH.read_text())["paper_wh_per_unit"])


def wh_per_unit(model: EnergyModel) -> float:
    """Wh per unit of `model`'s energy: 1 for a model in Wh; for the paper's units, the factor fitted
    to the batteries by `dream bench energy`, so that feasibility is judged in Wh either way."""
    if model.unit == "Wh":
        return 1.0
    return _paper_wh_per_unit()
