"""The robot's battery: a real PyBaMM cell model, drawn from once per control tick.

One `Battery` per agent process. Each tick the agent calls `draw(power, dt)`; the current for the
tick is the power over the last terminal voltage of the pack. PyBaMM integrates the cell with the
current as an input parameter (PyBaMM's stepping pattern: model -> parameters with
"Current function [A]" as "[input]" -> IDAKLU solver -> `solver.step(..., inputs=..., save=False)`),
but not every tick: the state of charge changes over seconds, so the model is stepped once per
`interval` seconds with the current averaged exactly over it, and in between the reading is
coulomb-counted and its voltage corrected by the pack's internal resistance (docs/battery.md,
"Stepping at its own pace").

Building the model (state-of-health solve, parameters, mesh, discretisation) is most of the cost of
a `Battery` and is the same for every initial state of charge: `prepare_battery` does it once, in
a process that then forks its agents; each `Battery` sets up its own solver (PyBaMM's compiled
solver state does not survive a fork).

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
from typing import TYPE_CHECKING, Any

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

#: s. How often the model is stepped by default: its state changes over seconds, and one step of
#: 1 s costs the DFN about 1.5 times one of 0.1 s (`dream bench battery --parts cpu`: 5.8x less CPU a tick).
INTERVAL = 1.0
#: V, pack. Where the estimated voltage comes this close to cut-off the model is stepped every
#: tick, so that the pack is depleted at the tick where stepping every tick has it. It covers
#: the voltage's fall over one interval near cut-off with room to spare (docs/battery.md).
CUTOFF_MARGIN_V = 0.15
#: The voltage's response to a change of current changes with the state of charge, by a few per
#: cent a minute, and near the end of the discharge much faster: it is measured again after this
#: many seconds of model time, or once the voltage (less that response) has moved by this much.
PROBE_EVERY_S, PROBE_EVERY_V = 30.0, 0.05
#: A. The response is measured at currents this far either side of the last one (about the jump
#: between standing and driving).
PROBE_A = 1.0
#: A. Changes of current up to this are estimated; a larger one (building the pack, a fault)
#: steps the model at once, and every tick until it has had its full effect.
LINEAR_A = 1.5
#: The response is measured at this many points over `MEMORY` intervals (beyond them, it is
#: extrapolated with its slope decaying over `TAIL_S` seconds: a diffusion's response keeps
#: growing, ever more slowly).
PROBE_POINTS, MEMORY, TAIL_S = 20, 2, 4.0

#: Name -> PyBaMM's lithium-ion model of that name.
MODELS = {"dfn": "DFN", "spme": "SPMe", "spm": "SPM"}
_CURRENT = "Current function [A]"
_VOLTAGE, _CHARGE = "Voltage [V]", "Discharge capacity [A.h]"
_INITIAL = {
    electrode: f"Initial concentration in {electrode} electrode [mol.m-3]" for electrode in ("negative", "positive")
}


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
class _Cell:
    """One model built for any initial state of charge: the discretised model with the initial
    particle concentrations as inputs, and what the state-of-health solve found."""

    model: pybamm.BaseModel
    capacity_ah: float  # pack Ah between 0 and 100 % state of charge
    cutoff_v: float  # pack V
    stoichiometries: tuple[float, float, float, float]  # x_0, x_100, y_0, y_100
    c_max: tuple[float, float]  # mol/m3, negative and positive particles
    ocp: tuple[pybamm.Symbol, pybamm.Symbol]  # negative and positive OCP of stoichiometries "x", "y"
    values: pybamm.ParameterValues


#: (model, mesh points) -> what `prepare_battery` built for it.
_PREPARED: dict[tuple[str, int | None], _Cell] = {}


def _build_cell(model: str, mesh_points: int | None) -> _Cell:
    """Everything of a `Battery` that does not depend on its initial state of charge, and no solver."""
    if model not in MODELS:
        raise ValueError(f"unknown battery model {model!r}; choose from {sorted(MODELS)}")
    pybamm = load_pybamm()
    cell = getattr(pybamm.lithium_ion, MODELS[model])()
    values = cell_parameters()
    param = cell.param
    idle = {_CURRENT: 0.0}  # the state-of-health solve sees every input, though unused
    esoh = pybamm.lithium_ion.ElectrodeSOHSolver(values, param=param)
    x_0, x_100, y_100, y_0 = (float(s) for s in esoh.get_min_max_stoichiometries(inputs=idle))
    c_max = (float(values.evaluate(param.n.prim.c_max)), float(values.evaluate(param.p.prim.c_max)))
    temperature = values["Initial temperature [K]"]
    ocp = (
        param.n.prim.U(pybamm.InputParameter("x"), temperature),
        param.p.prim.U(pybamm.InputParameter("y"), temperature),
    )
    capacity_ah = float(values.evaluate(param.n.Q_init) * (x_100 - x_0))
    cutoff_v = CELLS_SERIES * float(values["Lower voltage cut-off [V]"])
    values.update(dict.fromkeys(_INITIAL.values(), "[input]"))
    processed = values.process_model(cell, inplace=False, delayed_variable_processing=True)
    geometry = cell.default_geometry
    values.process_geometry(geometry)
    var_pts = cell.default_var_pts
    if mesh_points is not None:
        var_pts = {**var_pts, **dict.fromkeys(("x_n", "x_s", "x_p", "r_n", "r_p"), mesh_points)}
    mesh = pybamm.Mesh(geometry, cell.default_submesh_types, var_pts)
    disc = pybamm.Discretisation(mesh, cell.default_spatial_methods)
    built = disc.process_model(processed, inplace=False, delayed_variable_processing=True)
    return _Cell(built, capacity_ah, cutoff_v, (x_0, x_100, y_0, y_100), c_max, ocp, values)


def prepare_battery(model: str = "dfn", mesh_points: int | None = None) -> None:
    """Build `model` on `mesh_points` once, for every `Battery` of it this process (or a process
    forked from it) makes later, whatever its initial state of charge. No solver is set up and no
    thread started, so that the process can fork safely afterwards."""
    if (model, mesh_points) not in _PREPARED:
        _PREPARED[model, mesh_points] = _build_cell(model, mesh_points)


@dataclass(frozen=True)
class BatteryReading:
    """The pack's state after a step: what an agent publishes every tick."""

    soc: float  # state of charge, 0..1, from the model's discharged charge
    voltage: float  # terminal voltage of the pack, V
    current: float  # pack current during the step, A (0 once depleted)
    energy_wh: float  # energy drawn from the pack since it was built, Wh (sum of I·V·dt over steps)
    depleted: bool  # the terminal voltage has reached the cut-off


class _Kernel:
    """How much further the voltage has fallen, in V per A, by the age of a step of current: measured
    every `spacing` seconds over the memory, and beyond it growing on at its last slope, which
    decays over `TAIL_S` (so that the response has no kink where the measurement ends)."""

    def __init__(self, values: tuple[float, ...] = (0.0,), spacing: float = 1.0) -> None:
        self.values, self.spacing = values, spacing
        self.memory = spacing * (len(values) - 1)
        #: V/A that the response grows by beyond the memory, in all
        self.tail = (values[-1] - values[-2]) / spacing * TAIL_S if len(values) > 1 else 0.0

    def __call__(self, age_s: float) -> float:
        at = age_s / self.spacing
        if at >= len(self.values) - 1:
            return self.values[-1] + self.tail * (1.0 - math.exp((self.memory - age_s) / TAIL_S))
        i = int(at)
        return self.values[i] + (at - i) * (self.values[i + 1] - self.values[i])


class _Steps:
    """The steps of a current over time: each moves the voltage by `-step * kernel(age)`. Steps older
    than the memory are kept only as two sums, which is all that the kernel's tail needs."""

    def __init__(self) -> None:
        self.steps: list[tuple[float, float]] = []  # (s, A), in time order
        self.total = 0.0  # A: the sum of the steps forgotten
        self.decaying, self.at = 0.0, 0.0  # A: their sum, each decayed over TAIL_S from it to `at`

    def add(self, time: float, step: float) -> None:
        if step:
            self.steps.append((time, step))

    def forget(self, time: float) -> None:
        """Fold the steps before `time` into the sums (each of them older than the memory from now on)."""
        self.decaying *= math.exp((self.at - time) / TAIL_S)
        self.at = time
        while self.steps and self.steps[0][0] < time:
            at, step = self.steps.pop(0)
            self.total += step
            self.decaying += step * math.exp((at - time) / TAIL_S)

    def response(self, time: float, kernel: _Kernel) -> float:
        """V: the sum of each step times the kernel at its age, for the steps before `time`."""
        tail = kernel.tail * math.exp((kernel.memory + self.at - time) / TAIL_S) * self.decaying
        old = (kernel.values[-1] + kernel.tail) * self.total - tail
        return old + sum(step * kernel(time - at) for at, step in self.steps if at < time)


class Battery:
    """A pack of `CELLS_SERIES` cells simulated by one PyBaMM model (`dfn`, `spme` or `spm`).

    State of charge is `initial_soc` minus the charge drawn over the cell's capacity between 0 and
    100 % (PyBaMM's electrode state-of-health window, the same one that `initial_soc` is defined
    on), so it never rises while current flows out. Once the terminal voltage reaches cut-off the
    pack is depleted: `draw` then returns that state and never raises. `reading` is the last
    state, `time_s` the time drawn so far, `capacity_ah` the pack's charge between 0 and 100 % and
    `cutoff_v` its cut-off voltage.

    The model is stepped once per `interval` seconds of drawing with the charge drawn over it (so
    the current averaged exactly); an `interval` at or under the tick (0, say) steps it every tick,
    as a model of its own. Between steps the state of charge is counted from the charge drawn, and
    the voltage is estimated to first order in the change of current: the model's voltage, how it
    was moving at a steady current, and the response to every change of current since (the
    current each tick drew against the one the model was given), with the response to a change of
    current measured on the model (`_probe`) every `PROBE_EVERY_S` or `PROBE_EVERY_V`. A change
    larger than `LINEAR_A`, or an estimate within `CUTOFF_MARGIN_V` of cut-off, steps the model at
    once.

    `mesh_points` sets the finite-volume points in every electrode, the separator and each
    particle (PyBaMM's default is 20). With 10 a DFN step costs 40 % less, the 900 s
    discharge ends 1 s later and the voltage differs by at most about 30 mV from a 40-point mesh.
    The model comes from `prepare_battery`'s cache if it built this one, and is built here if not.
    """

    def __init__(
        self, model: str = "dfn", initial_soc: float = 1.0, mesh_points: int | None = None, interval: float = INTERVAL
    ) -> None:
        if not 0.0 <= initial_soc <= 1.0:
            raise ValueError(f"initial_soc must be in 0..1, got {initial_soc}")
        if not (math.isfinite(interval) and interval >= 0.0):
            raise ValueError(f"interval must be finite and >= 0 s, got {interval}")
        cell = _PREPARED.get((model, mesh_points)) or _build_cell(model, mesh_points)
        self.model, self.initial_soc, self.interval = model, initial_soc, interval
        self.capacity_ah, self.cutoff_v = cell.capacity_ah, cell.cutoff_v
        pybamm = self._pybamm = load_pybamm()
        x_0, x_100, y_0, y_100 = cell.stoichiometries
        x, y = x_0 + initial_soc * (x_100 - x_0), y_0 - initial_soc * (y_0 - y_100)
        self._inputs = {_INITIAL["negative"]: x * cell.c_max[0], _INITIAL["positive"]: y * cell.c_max[1]}
        self._model = cell.model
        self._solver = pybamm.IDAKLUSolver(options={"num_threads": 1}, output_variables=[_VOLTAGE, _CHARGE])
        self._solution: Any = None  # the model's last step (a pybamm.Solution)
        u_n, u_p = (float(cell.values.evaluate(u, inputs={"x": x, "y": y})) for u in cell.ocp)
        # The model at its last step: time (s), discharged charge (Ah), voltage, the current it drew.
        self._model_t, self._model_ah, self._model_v, self._model_a = 0.0, 0.0, CELLS_SERIES * (u_p - u_n), 0.0
        # drawn since then and not yet given to the model: A·s, s, ticks
        self._pending_as, self._pending_s, self._pending_n = 0.0, 0.0, 0
        self._exact_until = -math.inf  # model time until which every tick is stepped
        self._drawn, self._given = _Steps(), _Steps()  # the current drawn, and the current the model got
        self._drawn_a = 0.0  # the last tick's current
        # V: the model's last voltage with the response to its current taken out, and how fast that
        # moves (V/s). The response: at once, `_static` (A at the probe, V/A, V/A²) of the current;
        # later, `_kernel` more for each step of current.
        self._base, self._drift = self._model_v, 0.0
        self._starts: list[tuple[float, float, float]] = []  # the model's recent steps: start s, V, A before
        self._static, self._kernel = (0.0, 0.0, 0.0), _Kernel()
        self._probed_t, self._probed_v = -math.inf, self._base  # when it was measured: s, V of `_base`
        self.reading = BatteryReading(
            soc=initial_soc, voltage=self._model_v, current=0.0, energy_wh=0.0, depleted=False
        )
        # The solver sets itself up on its first step (about 0.13 s): pay that here, with a step too
        # small to matter (1 ms at 0.1 A, counted like any other), and not in the first tick of a
        # mission, where every agent would pay it at once. (At rest a full cell trips the
        # maximum-voltage event, so the warm-up step draws a little current.)
        self._draw(0.1, 1e-3, step=True)

    @property
    def time_s(self) -> float:
        """Seconds drawn so far: the model's time and what it has not been given yet."""
        return self._model_t + self._pending_s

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
        return self._draw(current_a, dt, step=False)

    def _draw(self, current_a: float, dt: float, step: bool) -> BatteryReading:
        """Count the draw, and step the model over what was drawn since its last step if `step`,
        if its interval is full, or if its estimate cannot be trusted (near cut-off; within
        `MEMORY` intervals of a change of current larger than `LINEAR_A`)."""
        if self.reading.depleted:
            self.reading = replace(self.reading, current=0.0)
            return self.reading
        if abs(current_a - self._model_a) > LINEAR_A:
            # beyond the linear response: the model takes the draw before the change on its own,
            # and every tick until the change has had its full effect
            if self._pending_n and (self._advance() is None or self._ended):
                self.reading = replace(self.reading, current=0.0, depleted=True)
                return self.reading
            self._exact_until = self.time_s + MEMORY * self.interval
        self._drawn.add(self.time_s, current_a - self._drawn_a)
        self._drawn_a = current_a
        self._pending_as += current_a * dt
        self._pending_s += dt
        self._pending_n += 1
        voltage = self._estimate(current_a) + self._drift * self._pending_s
        if (
            step
            or self._pending_s >= self.interval - 1e-9
            or self.time_s <= self._exact_until
            or voltage < self.cutoff_v + CUTOFF_MARGIN_V
        ):
            pending_s = self._pending_s
            sol = self._advance()
            if sol is None:
                return self.reading
            # A step cut short by cut-off drew this tick only for what was left of it.
            dt = max(0.0, dt - (pending_s - float(sol.t[-1] - sol.t[0])))
            voltage = self._estimate(current_a)
        # Energy at the end-of-tick voltage: within 2e-5 of PyBaMM's own integral ("calculate
        # discharge energy", which costs SPMe 0.5 ms a step) even when the power jumps every tick.
        self.reading = BatteryReading(
            soc=max(0.0, self.initial_soc - (self._model_ah + self._pending_as / 3600) / self.capacity_ah),
            voltage=voltage,
            current=current_a,
            energy_wh=self.reading.energy_wh + current_a * voltage * dt / 3600,
            depleted=self._ended,
        )
        return self.reading

    @property
    def _ended(self) -> bool:
        """The model's last step ended at an event: cut-off."""
        return self._solution is not None and self._solution.termination != "final time"

    def _estimate(self, current_a: float) -> float:
        """The voltage at the model's last step, drawing `current_a` and what was drawn since."""
        return self._base - self._at_once(current_a) - self._drawn.response(self.time_s, self._kernel)

    def _at_once(self, current_a: float) -> float:
        """How far the voltage falls at once from drawing `current_a` (V, from the probe's current)."""
        at, slope, curve = self._static
        return (current_a - at) * (slope + curve * (current_a - at))

    def _solve(self, current_a: float, duration: float, points: int = 2) -> Any:
        """The model's solution at `points` evenly spaced times over `duration` seconds from its
        last step, at `current_a` (not kept)."""
        inputs = {**self._inputs, _CURRENT: current_a}
        t_interp = [duration * k / (points - 1) for k in range(points)] if points > 2 else None
        return self._solver.step(self._solution, self._model, duration, inputs=inputs, save=False, t_interp=t_interp)

    def _advance(self) -> Any:
        """Step the model over what was drawn since its last step, with the current averaged over
        it; then update the estimate's base, drift and (when due) response. The solution, or None
        where the load pulls the voltage under cut-off at once (the reading is then depleted)."""
        start, duration = self._model_t, self._pending_s
        # one tick: its own current, bit for bit as when every tick is stepped
        average = self._drawn_a if self._pending_n == 1 else self._pending_as / duration
        self._pending_as, self._pending_s, self._pending_n = 0.0, 0.0, 0
        try:
            sol = self._solve(average, duration)
        except self._pybamm.SolverError as err:
            if "non-positive at initial conditions" not in str(err):
                raise
            # IDAKLU refuses to start the step.
            self.reading = replace(self.reading, current=0.0, depleted=True)
            return None
        self._solution = sol
        stepped = float(sol.t[-1] - sol.t[0])
        self._model_t += stepped
        self._model_ah = float(sol[_CHARGE].entries[-1])
        last_v, last_a = self._model_v, self._model_a
        self._model_v, self._model_a = CELLS_SERIES * float(sol[_VOLTAGE].entries[-1]), average
        self._given.add(start, average - last_a)
        since = self._model_t - self._probed_t
        due = self.interval > 0.0 and (since >= PROBE_EVERY_S or abs(self._base - self._probed_v) >= PROBE_EVERY_V)
        if due and not self._ended and average >= PROBE_A:
            self._probe()
        # The drift is taken over the steps of the last interval at least (one tick is too short a
        # time to tell it from how far the response to a change of current is off).
        self._starts.append((start, last_v, last_a))
        while len(self._starts) > 1 and self._starts[1][0] <= self._model_t - self.interval + 1e-9:
            self._starts.pop(0)
        since, since_v, since_a = self._starts[0]
        memory = since - MEMORY * self.interval
        self._drawn.forget(memory)
        self._given.forget(memory)
        since_base = since_v + self._at_once(since_a) + self._given.response(since, self._kernel)
        self._base = self._model_v + self._at_once(average) + self._given.response(self._model_t, self._kernel)
        self._drift = (self._base - since_base) / (self._model_t - since) if self._model_t > since else 0.0
        return sol

    def _probe(self) -> None:
        """Measure the voltage's response to a change of current on the model from its last step:
        two steps over `MEMORY` intervals at `PROBE_A` less and more than its last current. What
        they show at once fits the static response (a parabola through them and the last step),
        and the difference of what follows, the kernel. Kept as it was where either step would
        reach cut-off."""
        current = self._model_a
        try:
            sols = [
                self._solve(c, MEMORY * self.interval, PROBE_POINTS + 1) for c in (current - PROBE_A, current + PROBE_A)
            ]
        except self._pybamm.SolverError:
            return
        if all(sol.termination == "final time" for sol in sols):
            low, high = ([CELLS_SERIES * float(v) for v in sol[_VOLTAGE].entries] for sol in sols)
            fall_low, fall_high = self._model_v - low[0], self._model_v - high[0]  # at -/+ PROBE_A
            self._static = (current, (fall_high - fall_low) / (2 * PROBE_A), (fall_high + fall_low) / (2 * PROBE_A**2))
            values = tuple((a - b - low[0] + high[0]) / (2 * PROBE_A) for a, b in zip(low, high, strict=True))
            self._kernel = _Kernel(values, MEMORY * self.interval / PROBE_POINTS)
            self._probed_t, self._probed_v = self._model_t, self._base

    def drain_to(self, soc: float, current_a: float = 2.0) -> BatteryReading:
        """A sudden loss of charge (a fault: a short, a failing cell): draw `current_a` through the model
        until the state of charge is down to `soc`, in one step. Counted like any other draw."""
        charge_ah = (self.reading.soc - soc) * self.capacity_ah
        if charge_ah <= 0:
            return self.reading
        return self._draw(current_a, charge_ah * 3600 / current_a, step=True)
