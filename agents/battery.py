"""The robot's battery: a real PyBaMM cell model, stepped once per control tick.

One `Battery` per agent process, built in that process (PyBaMM's compiled solver state does not
survive a fork). Each tick the agent calls `draw(power, dt)`; the current for the step is the
power over the last terminal voltage of the pack, and PyBaMM integrates the cell over `dt` with
that current as an input parameter (PyBaMM's stepping pattern: model -> parameters with
"Current function [A]" as "[input]" -> IDAKLU solver -> `sim.step(dt, inputs=..., save=False)`).

The pack is three cells in series (a 12 V class pack, as the P3-DX's) of one cell chemistry,
Marquis2019: a Kokam SLPB 75106100 LCO/graphite pouch cell, PyBaMM's default parameter set for
its lithium-ion models. A robot that empties its pack in 900 s discharges it at about 4C; this
high-power cell delivers about 90 % of its capacity at 4C in the DFN model, where energy cells
such as Chen2020's LG M50 are cut off by electrolyte depletion within three minutes.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from types import ModuleType
from typing import TYPE_CHECKING

from agents.power import nominal_power

if TYPE_CHECKING:
    import pybamm

PARAMETER_SET = "Marquis2019"
#: Cells in series: 3 x 3.7 V nominal, the P3-DX's 12 V bus. One string, no parallel cells.
CELLS_SERIES = 3
#: The cell is the Marquis2019 pouch with its electrode width (so its area and capacity) scaled by
#: this factor, so that the DFN drawing the nominal power at constant power (a PyBaMM experiment,
#: "Discharge at 12.33 W until 3.105 V" a cell) reaches cut-off at 900 s. Found by bisection;
#: docs/battery.md.
AREA_SCALE = 1.139
#: V. Mean terminal voltage of one cell over that 900 s discharge (its Wh over its Ah), not the
#: 3.7 V of the datasheet: at 4C the cell sits well below its rest voltage. The nominal current is
#: the nominal power over this, so a constant-current test draws the nominal power on average and
#: lasts as long as the robot does.
LOADED_CELL_VOLTAGE = 3.47

#: Name -> PyBaMM's lithium-ion model of that name.
MODELS = {"dfn": "DFN", "spme": "SPMe", "spm": "SPM"}
_CURRENT = "Current function [A]"
_VOLTAGE, _CHARGE = "Voltage [V]", "Discharge capacity [A.h]"


def load_pybamm() -> ModuleType:
    """PyBaMM, imported on first use (it takes seconds), with its telemetry off unless the user
    chose otherwise: importing this module neither loads it nor touches the environment."""
    os.environ.setdefault("PYBAMM_DISABLE_TELEMETRY", "true")
    import pybamm

    return pybamm


def cell_parameters() -> pybamm.ParameterValues:
    """The sized cell's parameters, with the current an input so that every step can set it."""
    values = load_pybamm().ParameterValues(PARAMETER_SET)
    values.update(
        {
            "Electrode width [m]": values["Electrode width [m]"] * AREA_SCALE,
            "Nominal cell capacity [A.h]": values["Nominal cell capacity [A.h]"] * AREA_SCALE,
            _CURRENT: "[input]",
        }
    )
    return values


def nominal_current() -> float:
    """Pack current in A that draws the robot's nominal power at the pack's mean loaded voltage."""
    return nominal_power() / (CELLS_SERIES * LOADED_CELL_VOLTAGE)


@dataclass(frozen=True)
class BatteryReading:
    """The pack's state after a step: what an agent publishes every tick."""

    soc: float  # state of charge, 0..1, from the model's discharged charge
    voltage: float  # terminal voltage of the pack, V
    current: float  # pack current during the step, A (0 once depleted)
    energy_wh: float  # energy drawn from the pack since it was built, Wh (sum of I·V·dt over steps)
    depleted: bool  # the terminal voltage has reached the cut-off


class Battery:
    """A pack of `CELLS_SERIES` cells simulated by one PyBaMM model (`dfn`, `spme` or `spm`).

    State of charge is `initial_soc` minus the model's discharged charge over the cell's capacity
    between 0 and 100 % (PyBaMM's electrode state-of-health window, the same one that
    `initial_soc` is defined on), so it never rises while current flows out. Once the terminal
    voltage reaches cut-off the pack is depleted: `draw` then returns that state and never raises.
    `reading` is the last state, `time_s` the simulated time drawn so far, `capacity_ah` the
    pack's charge between 0 and 100 % and `cutoff_v` its cut-off voltage.

    `mesh_points` sets the finite-volume points in every electrode, the separator and each
    particle (PyBaMM's default is 20). With 10 a DFN step costs 40 % less, the 900 s
    discharge ends 1 s later and the voltage differs by at most about 30 mV from a 40-point mesh.
    """

    def __init__(self, model: str = "dfn", initial_soc: float = 1.0, mesh_points: int | None = None) -> None:
        if model not in MODELS:
            raise ValueError(f"unknown battery model {model!r}; choose from {sorted(MODELS)}")
        if not 0.0 <= initial_soc <= 1.0:
            raise ValueError(f"initial_soc must be in 0..1, got {initial_soc}")
        self.model = model
        self.initial_soc = initial_soc
        pybamm = self._pybamm = load_pybamm()
        cell = getattr(pybamm.lithium_ion, MODELS[model])()
        values = cell_parameters()
        idle = {_CURRENT: 0.0}  # the state-of-health solves see every input, though unused
        esoh = pybamm.lithium_ion.ElectrodeSOHSolver(values, param=cell.param)
        x_0, x_100, _, _ = esoh.get_min_max_stoichiometries(inputs=idle)
        #: Ah between 0 and 100 % state of charge (cells in series share one current).
        self.capacity_ah = float(values.evaluate(cell.param.n.Q_init) * (x_100 - x_0))
        u_n, u_p = esoh.get_initial_ocps(initial_soc, inputs=idle)
        self.cutoff_v = CELLS_SERIES * float(values["Lower voltage cut-off [V]"])
        solver = pybamm.IDAKLUSolver(options={"num_threads": 1}, output_variables=[_VOLTAGE, _CHARGE])
        domains = ("x_n", "x_s", "x_p", "r_n", "r_p")
        var_pts = None if mesh_points is None else dict.fromkeys(domains, mesh_points)
        self._sim = pybamm.Simulation(cell, parameter_values=values, solver=solver, var_pts=var_pts)
        self._sim.build(initial_soc=initial_soc, inputs=idle)
        self.reading = BatteryReading(
            soc=initial_soc, voltage=CELLS_SERIES * float(u_p - u_n), current=0.0, energy_wh=0.0, depleted=False
        )
        self.time_s = 0.0
        # The solver sets itself up on its first step (about 0.13 s): pay that here, with a step too
        # small to matter (1 ms at 0.1 A, counted like any other), and not in the first tick of a
        # mission, where every agent would pay it at once. (At rest a full cell trips the
        # maximum-voltage event, so the warm-up step draws a little current.)
        self.draw_current(0.1, 1e-3)

    def draw(self, power_w: float, dt: float) -> BatteryReading:
        """Draw `power_w` watts for `dt` seconds, as current at the last terminal voltage."""
        if not (math.isfinite(power_w) and power_w >= 0.0):
            raise ValueError(f"power must be finite and >= 0 W, got {power_w}")
        return self.draw_current(power_w / self.reading.voltage, dt)

    def draw_current(self, current_a: float, dt: float) -> BatteryReading:
        """Draw a constant `current_a` amperes out of the pack for `dt` seconds."""
        if not (math.isfinite(current_a) and current_a >= 0.0):
            raise ValueError(f"current must be finite and >= 0 A (no charging), got {current_a}")
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        if self.reading.depleted:
            self.reading = replace(self.reading, current=0.0)
            return self.reading
        try:
            sol = self._sim.step(dt, inputs={_CURRENT: current_a}, save=False)
        except self._pybamm.SolverError as err:
            if "non-positive at initial conditions" not in str(err):
                raise
            # The load pulls the voltage under cut-off at once: IDAKLU refuses to start the step.
            self.reading = replace(self.reading, current=0.0, depleted=True)
            return self.reading
        stepped = float(sol.t[-1] - sol.t[0])
        self.time_s += stepped
        charge = float(sol[_CHARGE].entries[-1])
        voltage = CELLS_SERIES * float(sol[_VOLTAGE].entries[-1])
        # Energy at the end-of-step voltage: within 2e-5 of PyBaMM's own integral ("calculate
        # discharge energy", which costs SPMe 0.5 ms a step) even when the power jumps every tick.
        self.reading = BatteryReading(
            soc=max(0.0, self.initial_soc - charge / self.capacity_ah),
            voltage=voltage,
            current=current_a,
            energy_wh=self.reading.energy_wh + current_a * voltage * stepped / 3600,
            depleted=sol.termination != "final time",
        )
        return self.reading

    def drain_to(self, soc: float, current_a: float = 2.0) -> BatteryReading:
        """A sudden loss of charge (a fault: a short, a failing cell): draw `current_a` through the model
        until the state of charge is down to `soc`, in one step. Counted like any other draw."""
        charge_ah = (self.reading.soc - soc) * self.capacity_ah
        if charge_ah <= 0:
            return self.reading
        return self.draw_current(current_a, charge_ah * 3600 / current_a)
