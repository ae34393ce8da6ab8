"""The MD engine: cohesive dissipative LJ particles under plane shear (paper Sec. II, App. A).

Model (Sec. II A): LJ truncated, not shifted, at r_c (Eq. LJ) plus the dashpot
F = -zeta Theta(sigma - r)(v_ij . r_hat) r_hat (Eq. dashpot); Newtonian dynamics m r'' = F
(no SLLOD); Lees-Edwards boundary (flow y, gradient z) or the flat moving walls of App. A.

Set-up (Sec. II B): random placement of N particles in the box of density n*, overlap removal
by steepest descent of a soft repulsion, WCA equilibration at T = init_temperature for
equilibration_time with a Berendsen thermostat (the only thermostat: it acts in equilibration
only), then the switch to LJ + dashpot under shear at t = 0. By default (the paper's start,
``start == "boundary-driven"``) the particles keep their equilibrium velocities and the shear
enters through the boundary only; with ``impose_profile`` the linear profile gamma-dot z e_y is
added to the velocities at the switch (``start == "imposed-profile"``).

Integrator: velocity Verlet with a predicted velocity for the velocity-dependent force,
v(t+dt/2) = v + dt/2 F(t); x += dt v(t+dt/2); v_pred = v(t+dt/2) + dt/2 F(t);
F(t+dt) = F(x(t+dt), v_pred); v(t+dt) = v(t+dt/2) + dt/2 F(t+dt) (global error O(dt^2)).

Energy budget (derived in docs/md.md): d(K + U)/dt = P - Qdot between boundary crossings, with
the boundary power P = gamma-dot L sum_pairs n_ij F_ij,y (n_ij the z image of the pair, F_ij the
total pair force on i) and the dashpot dissipation Qdot = zeta sum_{r<1} (v_ij . r_hat)^2 >= 0;
a particle crossing the Lees-Edwards boundary changes K by the jump of its velocity (a wall
reflection likewise). The engine integrates W = int P dt (trapezoid) + sum of jumps (evaluated at
the half-step velocity, i.e. the midpoint of the step in which the crossing happens) and
Q = int Qdot dt (trapezoid); K + U - W + Q is conserved to O(dt^2).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from md.core import _kernels as K
from md.core.box import Box, wrap_offset
from md.core.errors import BlowUpError, displacement_error
from md.core.frame import Frame
from md.core.neighbors import REBUILD_RULES, NeighborList
from md.core.omp import using_threads
from md.core.pair import lj_energy
from md.engine.checkpoint import load_checkpoint, save_checkpoint
from md.scene import MDScene
from powdershear import ParameterError, Timer, check_choice, check_int, check_real, check_seed
from powdershear import progress as progress_bar

__all__ = ["Simulation", "BlowUpError", "WCA_CUTOFF"]

WCA_CUTOFF = 2.0 ** (1.0 / 6.0)
#: below this N the kernels run on one thread by default: thread start-up and barriers cost
#: more than they save on small systems, above all on a shared machine
SERIAL_BELOW = 3000
_OVERLAP_DISTANCE = 0.85  # smallest pair distance accepted after overlap removal [sigma]
_OVERLAP_MAX_ITER = 5000
_THERMOSTAT_TAU = 0.5  # Berendsen time constant of the equilibration stage [t0]


class Simulation:
    """One MD run of ``scene`` (an :class:`md.scene.MDScene`) from ``seed``.

    Construction places the particles and removes overlaps; :meth:`equilibrate` runs the WCA
    stage and switches to the sheared LJ + dashpot system; :meth:`run` advances it with
    observers (callables taking the simulation, see md/engine/observers.py). :meth:`frame` gives the
    current configuration in particle-id order. :meth:`set_configuration` replaces the random
    placement by given positions (a pre-formed plate, say). Jobs run it through the run driver
    (md/engine/driver.py), which owns thermo, trajectory, checkpoints and resume.
    """

    def __init__(self, scene: MDScene, seed: int = 0, *, threads: int | None = None,
                 _restore: dict | None = None):
        if not isinstance(scene, MDScene):
            raise ParameterError("scene", type(scene).__name__, "an md.scene.MDScene")
        self.scene = scene
        self.seed = check_seed("seed", seed)
        import numba

        nmax = numba.config.NUMBA_NUM_THREADS
        if threads is None:  # results do not depend on it (fixed chunks), only the speed does
            threads = 1 if scene.N < SERIAL_BELOW else nmax
        self.threads = check_int("threads", threads, 1, nmax)
        self.N = scene.N
        self.L = scene.box_length
        self.dt = scene.dt
        self.rng = np.random.default_rng(self.seed)
        self.fbuf = np.zeros((K.NCHUNK, self.N, 3))
        self.acc = np.zeros((K.NCHUNK, K.NACC))
        self.dacc = np.zeros((K.NCHUNK, K.NDRIFT))
        self.stage = "setup"
        self.step = 0  # sheared steps since the switch
        self.rebuilds = 0
        self.timings = {"setup_seconds": 0.0, "equilibration_seconds": 0.0, "run_seconds": 0.0}
        self.last_checkpoint: str | None = None
        self.steps_run = 0
        self.always_rebuild = False  # rebuild the list every step (tests)
        if scene.boundary == "walls":
            self.boundary = "walls"
        elif scene.shear_rate == 0.0:
            self.boundary = "periodic"
        else:
            self.boundary = "lees-edwards"
        self.gamma = scene.shear_rate
        self.zeta = scene.dissipation
        self.dashpot = self.zeta > 0.0
        # the production box is checked right away (minimum-image limit)
        self._shear_box = Box(self.L, self.gamma, 0.0, self.boundary, scene.cutoff + scene.skin)
        self.ids = np.arange(self.N, dtype=np.int64)
        #: how the configuration was made: "random" (the paper's placement) or the name given
        #: to :meth:`set_configuration`; recorded in checkpoints and the model
        self.initial = "random"
        if _restore is not None:
            self._restore(_restore)
            return
        with Timer() as t, using_threads(self.threads):
            self._place()
        self.timings["setup_seconds"] = t.seconds

    # ---- what the run is -------------------------------------------------------------------
    @property
    def model(self) -> dict:
        """The model this scene needs (reported in the summary)."""
        return {
            "boundary": self.boundary,
            "forces": "LJ truncated at r_c (not shifted)" + (" + dashpot" if self.dashpot else ""),
            "dashpot_kernel": bool(self.dashpot),
            "integrator": ("velocity Verlet with predicted velocity" if self.dashpot
                           else "velocity Verlet"),
            "neighbors": getattr(self, "nlist", None) and self.nlist.method,
            "equilibration": f"WCA + Berendsen at T = {self.scene.init_temperature:g} "
                             f"for {self.scene.equilibration_time:g} t0",
            "start": self.scene.start,
            "initial": self.initial,
            "impose_profile": bool(self.scene.impose_profile),
            "threads": self.threads,
            "chunks": K.NCHUNK,
        }

    @property
    def time(self) -> float:
        return self.step * self.dt

    # ---- set-up ----------------------------------------------------------------------------
    def _place(self):
        """Random placement and overlap removal (soft-repulsion steepest descent)."""
        L, N = self.L, self.N
        mode = K.MODE_WALLS if self.boundary == "walls" else K.MODE_PERIODIC
        pos = self.rng.uniform(-0.5 * L, 0.5 * L, size=(N, 3))
        box = Box(L, 0.0, 0.0, "walls" if mode == K.MODE_WALLS else "periodic")
        nl = NeighborList(N, 1.0, 0.5, density=self.scene.density)
        force = np.zeros((N, 3))
        dummy = np.zeros((N, 3))
        max_move = 0.05
        rmin = 0.0
        for it in range(_OVERLAP_MAX_ITER):
            if it % 5 == 0:
                K.wrap_array(pos, dummy, L, 0.0, 0.0, mode)
                nl.build(pos, box)
            rmin = K.soft_descent_step(pos, nl.nl, nl.cnt, L, mode, 1.0, max_move, force)
            if rmin >= _OVERLAP_DISTANCE and it % 5 == 4:
                break
        else:
            raise ParameterError("density", self.scene.density,
                                 "a density at which N particles can be placed without overlap",
                                 f"smallest distance {rmin:.3f} < {_OVERLAP_DISTANCE} sigma "
                                 f"after {_OVERLAP_MAX_ITER} descent steps")
        K.wrap_array(pos, dummy, L, 0.0, 0.0, mode)
        vel = self.rng.normal(0.0, math.sqrt(self.scene.init_temperature), size=(N, 3))
        vel -= vel.mean(axis=0)
        self.pos = np.ascontiguousarray(pos)
        self.vel = np.ascontiguousarray(vel)
        self.force = np.zeros((N, 3))
        self.vpred = np.zeros((N, 3))
        self.stage = "placed"

    def set_configuration(self, positions, velocities=None, name: str = "given") -> Simulation:
        """Start from given positions (and velocities) instead of the random placement.

        Allowed only before the equilibration. ``positions`` is an (N, 3) array in the box
        (points outside are wrapped into [-L/2, L/2)); without ``velocities`` the Maxwell
        velocities drawn at set-up stay. ``name`` says what the configuration is (a pre-formed
        ``plate``, say); it is recorded in checkpoints (``initial``) and the model."""
        if self.stage != "placed":
            raise ParameterError("stage", self.stage, "'placed' (a configuration is set before "
                                 "the equilibration)")
        pos = self._checked_array("positions", positions)
        L = self.L
        out = (pos < -0.5 * L) | (pos >= 0.5 * L)
        if out.any():
            pos = np.where(out, pos - L * np.floor(pos / L + 0.5), pos)
        self.pos = np.ascontiguousarray(pos)
        if velocities is not None:
            self.vel = np.ascontiguousarray(self._checked_array("velocities", velocities))
        self.initial = str(name)
        return self

    def _checked_array(self, what: str, a) -> np.ndarray:
        a = np.array(a, dtype=np.float64)
        if a.shape != (self.N, 3):
            raise ParameterError(what, f"shape {a.shape}", f"an array of shape ({self.N}, 3)")
        if not np.all(np.isfinite(a)):
            raise ParameterError(what, "non-finite values", "finite numbers")
        return a

    def _configure(self, stage: str):
        """Box, list and force kernel of a stage: 'wca' (equilibration) or 'shear'."""
        sc = self.scene
        if stage == "wca":
            self.box = Box(self.L, 0.0, 0.0, "walls" if self.boundary == "walls" else "periodic",
                           WCA_CUTOFF + sc.skin)
            self.rc = WCA_CUTOFF
            self.eshift = 1.0
            self.use_dashpot = False
            self.g = 0.0
        else:
            self.box = Box(self.L, self.gamma, wrap_offset(self.gamma * self.L * self.time, self.L)
                           if self.boundary == "lees-edwards" else 0.0, self.boundary,
                           sc.cutoff + sc.skin)
            self.rc = sc.cutoff
            self.eshift = 0.0
            self.use_dashpot = self.dashpot
            self.g = self.gamma
        self.nlist = NeighborList(self.N, self.rc, sc.skin, density=max(sc.density, 0.9),
                                  rule=sc.rebuild_rule)
        self._rebuild(self.time)

    def set_neighbor_list(self, skin: float | None = None,
                          rebuild_rule: str | None = None) -> Simulation:
        """Build a new neighbour list for the sheared stage, optionally with another skin or
        rebuild rule (written into ``scene``); positions and velocities are unchanged.

        Parameters
        ----------
        skin : float, optional
            The list's skin [sigma].
        rebuild_rule : str, optional
            One of :data:`md.core.neighbors.REBUILD_RULES`.

        Returns
        -------
        Simulation
            ``self``.

        Raises
        ------
        ParameterError
            If the run is not in its sheared stage, or on a bad skin or rule.
        """
        if self.stage != "sheared":
            raise ParameterError("stage", self.stage, "a sheared run (after equilibrate())")
        changes = {}
        if skin is not None:
            changes["skin"] = check_real("skin", skin, 0.0, lo_open=True)
        if rebuild_rule is not None:
            changes["rebuild_rule"] = check_choice("rebuild_rule", rebuild_rule, REBUILD_RULES)
        if changes:
            self.scene = dataclasses.replace(self.scene, **changes)
        self._configure("shear")
        return self

    def _rebuild(self, t):
        self.nlist.set_reference(self.pos, self.vel, self.box)  # the rebuild rule's flow, skins
        perm = self.nlist.build(self.pos, self.box)
        if perm is not None:
            for name in ("vel", "force", "vpred"):
                a = getattr(self, name)
                out = np.empty_like(a)
                K.gather_rows(perm, a, out)
                setattr(self, name, out)
            self.ids = self.ids[perm]
        self.xref = self.pos.copy()
        self.tbuild = t
        self.rebuilds += 1

    def request_rebuild(self):
        """Rebuild (and re-sort) the list now; the forces of this step are kept. Checkpoints do
        this so that an original and a restarted run sum the forces in the same order."""
        self._rebuild(self.time)

    def _compute_forces(self, vel_for_dashpot, full: bool = True, force=None, fbuf=None,
                        acc=None):
        """Forces into ``self.force``; with ``full`` also U, virials and the pair count."""
        b = self.box
        force = self.force if force is None else force
        fbuf = self.fbuf if fbuf is None else fbuf
        acc = self.acc if acc is None else acc
        nl, cnt, gL, rc2 = self.nlist.nl, self.nlist.cnt, self.g * b.L, self.rc**2
        bd = self.nlist.bounds
        if self.use_dashpot and full:
            K.forces_lj_dashpot(self.pos, vel_for_dashpot, nl, cnt, bd, b.L, b.offset, gL, b.mode,
                                rc2, self.zeta, True, fbuf, acc, force)
        elif self.use_dashpot:  # the same forces bit for bit, half the cost
            K.forces_lj_dashpot_lean(self.pos, vel_for_dashpot, nl, cnt, bd, b.L, b.offset, gL,
                                     b.mode, rc2, self.zeta, fbuf, acc, force)
        elif full:
            K.forces_lj(self.pos, nl, cnt, bd, b.L, b.offset, gL, b.mode, rc2, self.eshift, True,
                        fbuf, acc, force)
        else:
            K.forces_lj_lean(self.pos, nl, cnt, bd, b.L, b.offset, gL, b.mode, rc2, self.eshift,
                             fbuf, acc, force)
        a = acc.sum(axis=0)
        if acc is self.acc:
            self.accsum = a
            self._full = bool(full)
        return a

    def _ensure_full(self):
        """Make U, virials and pair count of the current step available (a measurement: the
        forces are recomputed into scratch arrays, the state is not touched)."""
        if getattr(self, "_full", True):
            return
        self._compute_forces(self.vpred, True, force=np.empty_like(self.force),
                             fbuf=np.empty_like(self.fbuf))

    def _advance(self, t_new: float, offset_new: float, check: bool = True, full: bool = True):
        """One velocity-Verlet step to time t_new; returns (kinetic energy of the jumps,
        summed force accumulators)."""
        b = self.box
        nl = self.nlist
        nrm = nl.strain_norm(t_new - self.tbuild)
        K.kick_drift(self.pos, self.vel, self.force, self.vpred, self.xref, nl.uref, nl.sk, nrm,
                     t_new - self.tbuild, self.dt, b.L, offset_new, self.g, b.mode,
                     self.use_dashpot, self.dacc)
        if offset_new != b.offset:
            self.box = Box(b.L, b.shear_rate, offset_new, b.boundary, b.interaction_range)
        d = self.dacc
        dstep = float(d[:, K.D_STEP].max())
        if check and not (dstep <= 0.5 * self.scene.skin):
            raise displacement_error(self.scene.skin, self.dt, self.step + 1, dstep,
                                     " (non-affine)", self.last_checkpoint)
        b12 = np.sort(np.concatenate([d[:, K.D_BUILD1], d[:, K.D_BUILD2]]))
        if self.always_rebuild or nl.needs_rebuild(b12[-1], b12[-2], nrm):
            self._rebuild(t_new)
        a = self._compute_forces(self.vpred, full)
        K.kick(self.vel, self.force, self.dt)
        self.crossings += int(d[:, K.D_CROSS].sum())
        return float(d[:, K.D_JUMP].sum()), a

    # ---- equilibration ---------------------------------------------------------------------
    def equilibrate(self, progress=None) -> Simulation:
        """WCA equilibration at T = init_temperature for equilibration_time (Sec. II B), with a
        Berendsen thermostat, then the switch to the sheared LJ + dashpot system."""
        if self.stage not in ("placed",):
            return self
        sc = self.scene
        nsteps = int(round(sc.equilibration_time / self.dt))
        self.crossings = 0
        with Timer() as tm, using_threads(self.threads):
            self._configure("wca")
            self._compute_forces(self.vel)
            T0 = sc.init_temperature
            dof = 3 * (self.N - 1)
            lam_rate = self.dt / _THERMOSTAT_TAU
            bar = progress_bar(range(nsteps), desc="equilibration (WCA)", enabled=progress)
            for k in bar:
                tloc = (k + 1) * self.dt
                self._advance_wca(tloc)
                kin = float(np.einsum("ij,ij->", self.vel, self.vel))
                T = kin / dof
                if not math.isfinite(T):
                    raise BlowUpError(self.dt, 0, "NaN during the WCA equilibration")
                if T > 0:
                    self.vel *= math.sqrt(max(0.0, 1.0 + lam_rate * (T0 / T - 1.0)))
            if hasattr(bar, "close"):
                bar.close()
            self.equilibration_temperature = float(np.einsum("ij,ij->", self.vel, self.vel)) / dof
            self._switch()
        self.timings["equilibration_seconds"] = tm.seconds
        return self

    def _advance_wca(self, tloc):
        # the WCA stage has its own clock: tbuild is measured in it
        b = self.box
        nl = self.nlist
        nrm = nl.strain_norm(tloc - self.tbuild)
        K.kick_drift(self.pos, self.vel, self.force, self.vpred, self.xref, nl.uref, nl.sk, nrm,
                     tloc - self.tbuild, self.dt, b.L, 0.0, 0.0, b.mode, False, self.dacc)
        d = self.dacc
        dstep = float(d[:, K.D_STEP].max())
        if not (dstep <= 0.5 * self.scene.skin):
            raise displacement_error(self.scene.skin, self.dt, 0, dstep, " of the WCA equilibration")
        b12 = np.sort(np.concatenate([d[:, K.D_BUILD1], d[:, K.D_BUILD2]]))
        if nl.needs_rebuild(b12[-1], b12[-2], nrm):
            self._rebuild(tloc)
        self._compute_forces(self.vel, False)
        K.kick(self.vel, self.force, self.dt)

    def _switch(self):
        """End of equilibration: t = 0, LJ + dashpot, the sheared boundary, optional profile."""
        self.step = 0
        self.rebuilds = 0
        self.crossings = 0
        if self.scene.impose_profile and self.gamma != 0.0:
            self.vel[:, 1] += self.gamma * self.pos[:, 2]
        self._configure("shear")
        self.vpred[:] = self.vel
        a = self._compute_forces(self.vel)
        self.power_prev = float(a[K.A_POWER])
        self.diss_prev = float(a[K.A_DISS])
        self.work_forces = 0.0
        self.work_jumps = 0.0
        self.dissipated = 0.0
        self.E0 = self.kinetic_energy() + float(a[K.A_U])
        self.pairs0 = int(a[K.A_PAIRS])
        self.stage = "sheared"

    # ---- production ------------------------------------------------------------------------
    def run(self, steps: int, observers: Sequence = (), progress=None) -> Simulation:
        """Advance ``steps`` sheared steps; call each observer ``obs(self)`` whenever
        ``self.step % obs.every == 0`` (observers without ``every`` are called every step), and
        ``obs.start(self)`` / ``obs.finish(self)`` when present."""
        steps = check_int("steps", steps, 0)
        if self.stage != "sheared":
            self.equilibrate(progress=progress)
        for o in observers:
            if hasattr(o, "start"):
                o.start(self)
        gL = self.gamma * self.L
        le = self.boundary == "lees-edwards"
        hdt = 0.5 * self.dt
        bar = progress_bar(range(steps), desc="shear", enabled=progress)
        step0 = self.step
        t0 = time.perf_counter()
        threads = using_threads(self.threads)
        threads.__enter__()
        try:
            everys = [getattr(o, "every", 1) for o in observers]
            last = step0 + steps
            for _ in bar:
                nxt = self.step + 1
                t_new = nxt * self.dt
                off = wrap_offset(gL * t_new, self.L) if le else 0.0
                full = nxt == last or any(e and nxt % e == 0 for e in everys)
                jump, a = self._advance(t_new, off, full=full)
                p, q = float(a[K.A_POWER]), float(a[K.A_DISS])
                self.work_forces += hdt * (self.power_prev + p)
                self.dissipated += hdt * (self.diss_prev + q)
                self.work_jumps += jump
                self.power_prev, self.diss_prev = p, q
                self.step += 1
                for o, every in zip(observers, everys, strict=True):
                    if every and self.step % every == 0:
                        o(self)
        finally:
            threads.__exit__()
            self.timings["run_seconds"] += time.perf_counter() - t0
            self.steps_run += self.step - step0
            if hasattr(bar, "close"):
                bar.close()
            for o in observers:
                if hasattr(o, "finish"):
                    o.finish(self)
        return self

    # ---- observables -----------------------------------------------------------------------
    def kinetic_energy(self) -> float:
        return 0.5 * float(np.einsum("ij,ij->", self.vel, self.vel))

    def potential_energy(self) -> float:
        self._ensure_full()
        return float(self.accsum[K.A_U])

    def observables(self) -> dict:
        """Instantaneous observables at the current step (Sec. II): peculiar kinetic
        temperature T = sum |v - gamma-dot z e_y|^2 / (3N) (m = 1), energies, the pressure tensor
        P = (kinetic + virial + dashpot) / V with its parts, the shear stress -P_yz, and the
        energy budget (W work through the boundary, Q dashpot dissipation)."""
        self._ensure_full()
        kin = np.empty(7)
        K.kinetic_tensor(self.pos, self.vel, self.g, kin)
        V = self.L**3
        a = self.accsum
        comps = ("xx", "yy", "zz", "xy", "xz", "yz")
        pk = kin[:6] / V
        pv = a[K.A_VIR:K.A_VIR + 6] / V
        pd = a[K.A_DVIR:K.A_DVIR + 6] / V
        ptot = pk + pv + pd
        Kl = float(kin[6])
        U = float(a[K.A_U])
        W = self.work_forces + self.work_jumps
        Q = self.dissipated
        out = {
            "step": self.step, "time": self.time,
            "temperature": float(kin[0] + kin[1] + kin[2]) / (3 * self.N),
            "kinetic_energy": Kl, "potential_energy": U, "total_energy": Kl + U,
            "potential_energy_per_particle": U / self.N,
            "shear_stress": -float(ptot[5]),
            "pressure": float(ptot[:3].mean()),
            "work_forces": self.work_forces, "work_jumps": self.work_jumps, "work": W,
            "dissipation": Q, "dissipation_rate": float(a[K.A_DISS]),
            "boundary_power": float(a[K.A_POWER]),
            "cutoff_term": self.cutoff_term(),
            "budget_error": (Kl + U - self.E0) - W + Q - self.cutoff_term(),
            "neighbor_rebuilds": self.rebuilds, "crossings": self.crossings,
            "shear_offset": self.box.offset,
        }
        for name, arr in (("P", ptot), ("Pkin", pk), ("Pvir", pv), ("Pdash", pd)):
            for c, v in zip(comps, arr, strict=True):
                out[f"{name}_{c}"] = float(v)
        return out

    def cutoff_term(self) -> float:
        """U(r_c) times the change of the number of pairs inside r_c since the switch: the
        truncated-not-shifted LJ jumps by U(r_c) whenever a pair crosses r_c, with no force
        doing work (the forces are those of the potential shifted to zero at r_c)."""
        self._ensure_full()
        rc = self.scene.cutoff
        return lj_energy(rc) * (int(self.accsum[K.A_PAIRS]) - self.pairs0)

    def energy_budget(self) -> dict:
        """Delta(K + U) = W - Q + C since the switch: W the work through the sheared boundary
        (forces across it and velocity jumps), Q the dashpot dissipation, C the cutoff term."""
        o = self.observables()
        dE = o["total_energy"] - self.E0
        W, Q, C = o["work"], o["dissipation"], o["cutoff_term"]
        den = abs(W) + abs(Q)
        res = dE - W + Q - C
        return {"delta_energy": dE, "work": W, "work_forces": o["work_forces"],
                "work_jumps": o["work_jumps"], "dissipation": Q, "cutoff_term": C,
                "residual": res,
                "relative_residual": abs(res) / den if den > 0 else float("nan")}

    def frame(self) -> Frame:
        """The configuration in particle-id order (positions in [-L/2, L/2)^3, lab velocities)."""
        order = np.argsort(self.ids, kind="stable")
        return Frame(self.pos[order].copy(), self.vel[order].copy(), self.L,
                     shear_offset=self.box.offset if self.stage == "sheared" else 0.0,
                     shear_rate=self.gamma if self.stage == "sheared" else 0.0,
                     time=self.time, step=self.step, ids=self.ids[order].copy())

    # ---- checkpoints -----------------------------------------------------------------------
    @property
    def state(self) -> dict:
        """Everything a bit-for-bit restart needs (arrays in the current, cell-sorted order)."""
        if self.stage != "sheared":
            raise ParameterError("stage", self.stage, "'sheared' (checkpoints start after the "
                                 "equilibration)")
        return {
            "arrays": {"positions": self.pos, "velocities": self.vel, "forces": self.force,
                       "vpred": self.vpred, "ids": self.ids, "accumulators": self.acc},
            "scalars": {"step": self.step, "rebuilds": self.rebuilds,
                        "crossings": self.crossings, "power_prev": self.power_prev,
                        "diss_prev": self.diss_prev, "work_forces": self.work_forces,
                        "work_jumps": self.work_jumps, "dissipated": self.dissipated,
                        "E0": self.E0, "pairs0": self.pairs0, "shear_offset": self.box.offset,
                        "equilibration_temperature": getattr(self, "equilibration_temperature",
                                                             float("nan"))},
            "rng": self.rng.bit_generator.state,
        }

    def save_checkpoint(self, path) -> Path:
        """Rebuild the list (so a restart sums in the same order) and write the checkpoint."""
        self._ensure_full()
        self.request_rebuild()
        p = save_checkpoint(self, path)
        self.last_checkpoint = str(p)
        return p

    @classmethod
    def from_checkpoint(cls, path, threads: int | None = None) -> Simulation:
        """Restart from a checkpoint file (or the dict :func:`md.engine.checkpoint.load_checkpoint`
        returned for one)."""
        ck = path if isinstance(path, dict) else load_checkpoint(path)
        return cls(ck["scene"], ck["seed"], threads=threads, _restore=ck)

    def _restore(self, ck: dict):
        a, s = ck["arrays"], ck["scalars"]
        if a["positions"].shape != (self.N, 3):
            raise ParameterError("checkpoint", ck.get("path"), f"arrays for N = {self.N}")
        self.pos = np.ascontiguousarray(a["positions"])
        self.vel = np.ascontiguousarray(a["velocities"])
        self.force = np.ascontiguousarray(a["forces"])
        self.vpred = np.ascontiguousarray(a["vpred"])
        self.ids = np.ascontiguousarray(a["ids"]).astype(np.int64)
        self.step = int(s["step"])
        self.crossings = int(s["crossings"])
        self.power_prev = float(s["power_prev"])
        self.diss_prev = float(s["diss_prev"])
        self.work_forces = float(s["work_forces"])
        self.work_jumps = float(s["work_jumps"])
        self.dissipated = float(s["dissipated"])
        self.E0 = float(s["E0"])
        self.pairs0 = int(s["pairs0"])
        self.equilibration_temperature = float(s["equilibration_temperature"])
        self.rng.bit_generator.state = ck["rng"]
        with using_threads(self.threads):
            self._configure("shear")  # forced rebuild, as in the original run at this step
        self.rebuilds = int(s["rebuilds"])
        self.acc[:] = a["accumulators"]
        self.accsum = self.acc.sum(axis=0)
        self._full = True
        self.stage = "sheared"
        self.initial = str(ck.get("header", {}).get("initial", "random"))
        self.last_checkpoint = str(ck.get("path"))
