"""PSoC_GRP: the Generalized Roundabout Policy on its PSoC (thesis §2.1, §4.1.3; listing A.2.1).

A port of the "GRP component" C of appendix A.2.1, function by function:

=====================  ===========================================================
C (A.2.1)              here
=====================  ===========================================================
``main`` write cycle   :meth:`PsocGrp.on_write` (a completed master write, ``abBuffer``)
``main`` read cycle    :meth:`PsocGrp.on_read`  (``outBuffer``, 1 byte: ``Control``)
``DecisionMaking``     :meth:`PsocGrp.decision_making`
``ComputeCono``        :meth:`PsocGrp.compute_cono`
``ComputeConoA2``      :meth:`PsocGrp.compute_cono_a2`
``ThetaEqPhi``         :meth:`PsocGrp.theta_eq_phi`   (kernel :func:`theta_eq_phi_test`)
``ThetaInCono``        :meth:`PsocGrp.theta_in_cono`  (kernel :func:`theta_in_cone_test`)
``ThetaEqMax``         :meth:`PsocGrp.theta_eq_max`   (kernel :func:`theta_eq_max_test`)
``PhiInCono``          :meth:`PsocGrp.phi_in_cono`    (kernel :func:`phi_in_cone_test`)
``ComputeVTheta``      :meth:`PsocGrp.compute_v_theta`
``ComputeVPhi``        :meth:`PsocGrp.compute_v_phi`
``Distance``           :func:`distance`
``PVett`` ``PScal``    :func:`p_vett` :func:`p_scal`
``NormalizeVett``      :func:`normalize_vett`
``VettOrtoCCW/CW``     :func:`vett_orto_ccw` :func:`vett_orto_cw`
the ``switch``         :data:`TRANSITIONS` + :func:`next_control`
=====================  ===========================================================

The vector helpers, the four guard kernels and the transition table are written with
plain arithmetic, comparisons and ``&``/``|`` only, so they work on Python floats here
and on numpy arrays in :mod:`rain_twin.apps.policy`, the reference GRP, which imports them:
the firmware imports nothing but :mod:`rain_twin.core.protocol`, :mod:`rain_twin.core.units`
and the standard library, as a PSoC sees only its bus.

Frame: the firmware frame of :mod:`rain_twin.core.units` (image frame, X right, Y down,
degrees from +X towards +Y). The thesis's formulas are used there verbatim; every
coordinate the PSoC receives is a floor-plane pixel, so the cm radii are scaled by
:data:`SCALING` pixels per cm. Each deliberate deviation from the C is marked
``DEVIATION`` below and listed in docs/design/firmware.md, PSoC_GRP.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rain_twin.core import units
from rain_twin.core.protocol import (
    GRP_REPLY_LEN,
    I2C_START_BYTE,
    GrpFinalStatus,
    GrpStatus,
    MsgType,
    ProtocolError,
    State,
)

# --- constants of algoritmo.h / i2ccom.h (not printed in the thesis: chosen) -----------
SCALING = units.PX_PER_CM          # cm -> floor pixels: the radii RS, RC are cm, the frame is px
RC = units.R_C_CM                  # minimum turning radius R_C, cm (§6.1)
RS = units.R_S_CM                  # safety radius R_s, cm (units.py)
TOUCH_DISTANCE_PX = 2 * (RS + RC) * SCALING   # two reserved discs touch below this (164.9 px)

# sin of the heading error accepted on the *approach* side of phi (hold turns the heading
# towards phi from that side). HOLD turns at v/R_C = 2 rad/s; at the ~10 Hz localisation
# rate (§5.4) that is 0.2 rad per STATUS. A window at least one update wide makes the
# first in-window sample land on the self-correcting side (heading just past phi in the
# sense hold turns), so straight motion spirals into the goal instead of drifting off
# and costing a full hold circle. 0.2 = sin(11.5 deg).
SOGLIA_THETA_EQ_PHI = 0.2
# The C's literal overshoot bound and forward-cone cosine in ThetaEqPhi (sin > -0.25,
# cos > 0.25): kept as printed, named here.
THETA_EQ_PHI_OVERSHOOT = 0.25
THETA_EQ_PHI_MIN_COS = 0.25
# |sin(theta - max)| below which the heading "equals" the cone's max (ThetaEqMax) and
# counts as inside the cone at the max boundary (ThetaInCono). The same value for both,
# so that ThetaEqMax implies ThetaInCone: with SOGLIA_ZERO < SOGLIA_THETA_MAX the C
# would cycle HOLD->ROLL->STRAIGHT->HOLD pointing into the toucher, with
# SOGLIA_ZERO > SOGLIA_THETA_MAX it would go ROLL->ROLL2 and turn further into it.
# The window (2 asin 0.12 = 13.8 deg) is wider than one 11.5 deg hold step at 10 Hz,
# so a sweeping hold cannot jump over max.
SOGLIA_THETA_MAX = 0.12
SOGLIA_ZERO = SOGLIA_THETA_MAX
# GOAL_REACHED when the robot is this close to its goal position: 10 cm, the main
# process's goalThreshold (A.1.3), in pixels. It must exceed half the path
# covered between two localisations (3 cm at 0.3 m/s, 10 Hz) plus the disc centre's
# miss of the final disc centre, or the final hold circle can pass the goal unseen.
SOGLIA_DIST_NULL_CM = 10.0
SOGLIA_DIST_NULL = SOGLIA_DIST_NULL_CM * SCALING

# Distance() of the C: a neighbour at pixel (0, 0) means "no neighbour" (C2/C3 = 0).
NO_NEIGHBOUR_DISTANCE = 65535.0

# ToucherID bits (algoritmo.h, chosen)
SECONDO = 0x01
TERZO = 0x02

# Guardie bits (algoritmo.h, chosen). With ThetaInTh at bit 0, the C's ROLL2 guard
# ``Guardie & DistNull_MASK == DistNull_MASK`` (= ``Guardie & 1``) tests ThetaInCone.
ThetaInTh_MASK = 0x01
ThetaEqPhi_MASK = 0x02
ThetaEqMax_MASK = 0x04
PhiInCone_MASK = 0x08
DistNull_MASK = 0x10

I2C_OUTBUFFER_LENGTH = GRP_REPLY_LEN   # outBuffer: the one state byte
UNDRIVEN_BYTE = 0xFF                   # what an I2CHW slave clocks out past its buffer

Vec = tuple[Any, Any]   # (x, y) of floats, or of numpy arrays in rain_twin.apps.policy


# --- vector helpers of A.2.1 (array-generic: shared with rain_twin.apps.policy) ---------------
def p_vett(v1: Vec, v2: Vec) -> Any:
    """``PVett``: z component of ``v1 x v2``, positive when v2 is counter-clockwise of v1
    in the (X, Y) sense (the sense of positive headings)."""
    return v1[0] * v2[1] - v1[1] * v2[0]


def p_scal(v1: Vec, v2: Vec) -> Any:
    """``PScal``: dot product."""
    return v1[0] * v2[0] + v1[1] * v2[1]


def normalize_vett(v: Vec) -> Vec:
    """``NormalizeVett``; DEVIATION: a zero vector stays (0, 0) instead of NaN."""
    norm = (v[0] * v[0] + v[1] * v[1]) ** 0.5
    norm = norm + (norm == 0)          # 1 where zero, for floats and arrays alike
    return (v[0] / norm, v[1] / norm)


def vett_orto_ccw(v: Vec) -> Vec:
    """``VettOrtoCCW``: v turned +90 deg, ``(-vy, vx)``.

    The C's ``vy == 0`` branches return ``(0, +-1)``, the same direction with unit length;
    every use of the result is a sign test or is normalised first, so they are dropped.
    """
    return (-v[1], v[0])


def vett_orto_cw(v: Vec) -> Vec:
    """``VettOrtoCW``: v turned -90 deg, ``-VettOrtoCCW(v)``."""
    return (v[1], -v[0])


def distance(a1: Vec, a2: Vec) -> float:
    """``Distance``: Euclidean distance; 65535 when ``a2`` is (0, 0), the C's "no vehicle"."""
    if a2[0] == 0 and a2[1] == 0:
        return NO_NEIGHBOUR_DISTANCE
    return math.hypot(a1[0] - a2[0], a1[1] - a2[1])


# --- guard kernels (the parts of the C functions after their sentinel checks) -----------
def theta_in_cone_test(theta: Vec, vmax: Vec, vmin: Vec, soglia_zero: float) -> Any:
    """Core of ``ThetaInCono`` for a proper cone: unit heading ``theta``, unit bounds.

    The C: true if ``|pMax| < SOGLIA_ZERO and |pMin| < SOGLIA_ZERO`` or
    ``pMax >= 0 and pMin < 0`` (the strict/non-strict pair is exactly Theta^- = Theta
    minus its min). DEVIATION: a heading within SOGLIA_ZERO of max (and pointing along
    it) also counts, so that the tolerance ThetaEqMax allows at max holds with two
    touchers too; in the C the first clause can only be met when max and min are
    parallel (one toucher), so with two touchers a heading ThetaEqMax accepts just past
    max was "out of the cone" and the C cycled HOLD -> ROLL -> STRAIGHT -> HOLD.
    """
    p_max = p_vett(theta, vmax)
    p_min = p_vett(theta, vmin)
    near_both = (abs(p_max) < soglia_zero) & (abs(p_min) < soglia_zero)
    near_max = (abs(p_max) < soglia_zero) & (p_scal(theta, vmax) > 0)
    return near_both | near_max | ((p_max >= 0) & (p_min < 0))


def theta_eq_max_test(theta: Vec, vmax: Vec, soglia_theta_max: float) -> Any:
    """Core of ``ThetaEqMax``: heading parallel to the cone's max and pointing along it.

    The C tests ``PScal(Theta, MaxTheta) > 0`` on the unnormalised max; the sign does not
    depend on the length, so the normalised max is used for both terms.
    """
    return (abs(p_vett(theta, vmax)) < soglia_theta_max) & (p_scal(theta, vmax) > 0)


def theta_eq_phi_test(phi: Vec, theta: Vec, soglia: float,
                      overshoot: float = THETA_EQ_PHI_OVERSHOOT,
                      min_cos: float = THETA_EQ_PHI_MIN_COS) -> Any:
    """Core of ``ThetaEqPhi`` on unit vectors: ``-overshoot < sin(theta - phi) < soglia``
    and ``cos(theta - phi) > min_cos``. A zero phi (disc centre on the final one) is false."""
    pv = p_vett(phi, theta)
    return (pv < soglia) & (pv > -overshoot) & (p_scal(phi, theta) > min_cos)


def phi_in_cone_test(phi: Vec, vmax: Vec, vmin: Vec) -> Any:
    """Core of ``PhiInCono``: phi strictly inside the cone (``pMax > 0 and pMin < 0``).

    DEVIATION: the C replaces pMin by ``PVett(Phi, Phi)`` (= 0, so the guard is always
    false) when Control == ROLL; the twin computes it the same way in every state. No
    transition of the C reads PhiInCone, so this changes only the logged value.
    """
    return (p_vett(phi, vmax) > 0) & (p_vett(phi, vmin) < 0)


# --- the hybrid automaton's switch (shared with rain_twin.apps.policy) -----------------------
@dataclass(frozen=True)
class GrpGuards:
    """The guards of one DecisionMaking run (the C's ``Guardie`` and what they came from).

    The four flags and DistNull are bools here and numpy bool arrays in the reference
    policy; the rest is for logging. ``max_theta``/``min_theta`` are the cone bounds as the
    C computes them (unnormalised, pixels), ``(1, 1)`` when the cone is the whole circle
    (no toucher) and ``(0, 0)`` when it is empty.
    """

    theta_in_cone: Any
    theta_eq_phi: Any
    theta_eq_max: Any
    phi_in_cone: Any
    dist_null: Any
    num_touchers: Any = 0
    toucher_id: int = 0
    max_theta: Vec = (1.0, 1.0)
    min_theta: Vec = (1.0, 1.0)
    theta: Vec = (1.0, 0.0)
    phi: Vec = (0.0, 0.0)
    dist_to_goal: float = NO_NEIGHBOUR_DISTANCE

    @property
    def guardie(self) -> int:
        """The C's ``Guardie`` byte for these guards (scalar guards only)."""
        return ((ThetaInTh_MASK if self.theta_in_cone else 0)
                | (ThetaEqPhi_MASK if self.theta_eq_phi else 0)
                | (ThetaEqMax_MASK if self.theta_eq_max else 0)
                | (PhiInCone_MASK if self.phi_in_cone else 0)
                | (DistNull_MASK if self.dist_null else 0))


Predicate = Callable[[GrpGuards], Any]

# DecisionMaking's switch as data, rule by rule in the C's order of evaluation; a state
# whose rules are all false stays. ``x == 0`` is the C's ``(Guardie & X_MASK) == 0`` and
# works for bools and bool arrays. DEVIATION (ROLL2): the C's third term is
# ``Guardie & DistNull_MASK == DistNull_MASK``, which C parses as ``Guardie & 1``; the
# intent, DistNull, is used. The DistNull terms are dead in the twin's firmware (DistNull
# sends it to GOAL_REACHED first) but kept, as in the C, for the reference policy.
TRANSITIONS: dict[State, tuple[tuple[State, Predicate], ...]] = {
    State.STRAIGHT: (
        (State.HOLD, lambda g: (g.theta_in_cone == 0) | g.dist_null | (g.theta_eq_phi == 0)),
    ),
    State.HOLD: (
        (State.STRAIGHT, lambda g: g.theta_in_cone & g.theta_eq_phi & (g.dist_null == 0)),
        (State.ROLL, lambda g: g.theta_eq_max & (g.theta_eq_phi == 0) & (g.dist_null == 0)),
    ),
    State.ROLL: (
        (State.STRAIGHT, lambda g: (g.theta_in_cone == 0) | g.theta_eq_phi | g.dist_null),
        (State.ROLL2, lambda g: g.theta_in_cone & (g.theta_eq_max == 0)),
    ),
    State.ROLL2: (
        (State.HOLD, lambda g: g.theta_eq_phi | g.dist_null | (g.theta_in_cone == 0)),
    ),
}


def next_control(control: int, guards: GrpGuards) -> int:
    """One pass of DecisionMaking's ``switch(Control)`` (scalar guards)."""
    for target, predicate in TRANSITIONS.get(control, ()):   # IntEnum keys match ints
        if predicate(guards):
            return target
    return control


# --- the PSoC ---------------------------------------------------------------------------
class PsocGrp:
    """PSoC_GRP as an I2C slave: STATUS/FINAL_STATUS frames in, one state byte out.

    ``on_write`` is a completed master write into ``abBuffer``; ``on_read`` is a master
    read of ``outBuffer``. The thresholds default to the module constants; pass others to
    run the firmware at a different localisation rate. Counters: ``rejected`` (first byte
    not 0x7D), ``malformed`` (STATUS/FINAL_STATUS that protocol.py refuses),
    ``unknown`` (any other type byte), ``decisions`` (DecisionMaking runs).
    """

    def __init__(self, *, scaling: float = SCALING, rc_cm: float = RC, rs_cm: float = RS,
                 soglia_theta_eq_phi: float = SOGLIA_THETA_EQ_PHI,
                 soglia_theta_max: float = SOGLIA_THETA_MAX,
                 soglia_zero: float | None = None,
                 soglia_dist_null: float = SOGLIA_DIST_NULL) -> None:
        self.scaling = scaling
        self.rc, self.rs = rc_cm, rs_cm
        self.soglia_theta_eq_phi = soglia_theta_eq_phi
        self.soglia_theta_max = soglia_theta_max
        self.soglia_zero = soglia_theta_max if soglia_zero is None else soglia_zero
        self.soglia_dist_null = soglia_dist_null
        self.touch_distance = 2 * (rs_cm + rc_cm) * scaling
        # main(): outBuffer[0] = 0x00; Control = HOLD. Globals are zero-initialised in C:
        # until a FINAL_STATUS arrives the goal is pixel (0, 0), as on the PSoC.
        self.out_buffer = bytearray(I2C_OUTBUFFER_LENGTH)
        self.control: int = State.HOLD
        self.guardie = 0
        self.status = (0.0, 0.0, 0.0)           # Status.x, .y (px), .theta (rad)
        self.final_status = (0.0, 0.0, 0.0)     # FinalStatus
        self.final_center: Vec = (0, 0)         # FinalCenterx, FinalCentery
        self.c1: Vec = (0, 0)
        self.c2: Vec = (0, 0)
        self.c3: Vec = (0, 0)
        self.num_touchers = 0
        self.toucher_id = 0
        self.max_theta: Vec = (1.0, 1.0)
        self.min_theta: Vec = (1.0, 1.0)
        self.theta_v: Vec = (1.0, 0.0)          # Theta
        self.phi_v: Vec = (0.0, 0.0)            # Phi
        self.dist_to_goal = NO_NEIGHBOUR_DISTANCE
        self.last_guards: GrpGuards | None = None
        self.rejected = 0
        self.malformed = 0
        self.unknown = 0
        self.decisions = 0

    # -- I2C slave face -------------------------------------------------------------------
    def on_write(self, frame: bytes) -> None:
        """A completed master write (main's ``I2CHW_WR_COMPLETE`` branch). Never raises."""
        frame = bytes(frame)
        if len(frame) == 0 or frame[0] != I2C_START_BYTE:
            self.rejected += 1             # "Reject a packet if the first byte is not START"
            return
        msg_type = frame[1] if len(frame) > 1 else None
        if msg_type == MsgType.STATUS:
            try:
                msg = GrpStatus.decode(frame)
            except ProtocolError:
                self.malformed += 1
                return
            self._on_status(msg)
        elif msg_type == MsgType.FINAL_STATUS:
            try:
                goal = GrpFinalStatus.decode(frame)
            except ProtocolError:
                self.malformed += 1
                return
            self._on_final_status(goal)
        elif msg_type is None:
            self.malformed += 1
        else:
            self.unknown += 1
            self.out_buffer[0] = State.HOLD   # "Se arriva un comando sconosciuto"

    def on_read(self, n: int = GRP_REPLY_LEN) -> bytes:
        """A master read of ``n`` bytes; then, as main's read cycle, outBuffer[0] = Control."""
        data = bytes(self.out_buffer[:n]) + bytes([UNDRIVEN_BYTE]) * max(0, n - len(self.out_buffer))
        self.out_buffer[0] = self.control
        return data

    # -- main's switch on abBuffer[1] -------------------------------------------------------
    def _on_status(self, msg: GrpStatus) -> None:
        if self.control == State.GOAL_REACHED:
            # Stays until a new goal: the algorithm is not evaluated.
            self.out_buffer[0] = State.GOAL_REACHED
            return
        # DEVIATION: degrees -> rad with pi/180, not the C's 0.017444444 (0.05 % short).
        self.status = (float(msg.sx), float(msg.sy), math.radians(msg.theta))
        self.c1 = (msg.cx, msg.cy)
        # C2, C3 = 0 unless received (0 is Distance()'s "no neighbour").
        # DEVIATION: the C reads C3 only when N == 2, dropping it for N >= 3; the twin
        # takes the first two neighbours whenever N >= 2 (the PSoC holds only two).
        nbrs = msg.neighbours
        self.c2 = nbrs[0] if len(nbrs) >= 1 else (0, 0)
        self.c3 = nbrs[1] if len(nbrs) >= 2 else (0, 0)
        self.decision_making()
        self.out_buffer[0] = self.control

    def _on_final_status(self, goal: GrpFinalStatus) -> None:
        self.control = State.HOLD           # hybrid automaton state reset
        self.out_buffer[0] = self.control
        self.final_status = (float(goal.sx), float(goal.sy), math.radians(goal.theta))
        self.final_center = (goal.cx, goal.cy)
        self.guardie &= ~DistNull_MASK & 0xFF

    # -- A.2.1 algorithm --------------------------------------------------------------------
    def compute_v_theta(self) -> None:
        """``ComputeVTheta``: Theta = (cos, sin) of the heading."""
        th = self.status[2]
        self.theta_v = (math.cos(th), math.sin(th))

    def compute_v_phi(self) -> None:
        """``ComputeVPhi``: Phi = final disc centre - own disc centre (pixels)."""
        self.phi_v = (self.final_center[0] - self.c1[0], self.final_center[1] - self.c1[1])

    def compute_cono_a2(self) -> None:
        """``ComputeConoA2``: the cone of two touchers, intersection of two half-planes."""
        v0 = (self.c1[0] - self.c2[0], self.c1[1] - self.c2[1])
        v1 = (self.c1[0] - self.c3[0], self.c1[1] - self.c3[1])
        v_ris = (v0[0] + v1[0], v0[1] + v1[1])
        segno = p_vett(v0, v_ris)
        if segno > 0:
            self.min_theta = vett_orto_cw(v1)
            self.max_theta = vett_orto_ccw(v0)
        else:
            self.min_theta = vett_orto_cw(v0)
            self.max_theta = vett_orto_ccw(v1)

    def compute_cono(self) -> None:
        """``ComputeCono``: the admissible cone Theta from 0, 1 or 2 touching discs.

        DEVIATION: with no toucher the C sets only MaxTheta = (1, 1) and leaves MinTheta
        stale; the twin sets both. A toucher whose centre coincides with ours gives an
        empty cone, marked (0, 0) as in the C.
        """
        if self.num_touchers == 0:
            self.max_theta = (1.0, 1.0)
            self.min_theta = (1.0, 1.0)
            return
        if self.num_touchers == 1:
            other = self.c2 if self.toucher_id == SECONDO else self.c3
            a, b = self.c1[0] - other[0], self.c1[1] - other[1]
            self.max_theta = vett_orto_ccw((a, b))
            self.min_theta = (-self.max_theta[0], -self.max_theta[1])
            return
        self.compute_cono_a2()
        for other in (self.c2, self.c3):
            if other[0] == self.c1[0] and other[1] == self.c1[1]:
                self.max_theta = self.min_theta = (0.0, 0.0)

    def _cone_is_full(self) -> bool:
        # DEVIATION: the C tests MaxTheta == (1, 1), which a real toucher at offset
        # (-1, +1) px also produces; the twin asks NumTouchers instead.
        return self.num_touchers == 0

    def _cone_is_empty(self) -> bool:
        return self.max_theta[0] == 0 and self.max_theta[1] == 0

    def theta_in_cono(self) -> bool:
        """``ThetaInCono``: heading inside the admissible cone (Theta^-, with tolerance)."""
        if self._cone_is_full():
            return True
        if self._cone_is_empty():
            return False
        vmax = normalize_vett(self.max_theta)
        vmin = normalize_vett(self.min_theta)
        if self.num_touchers == 1:
            vmin = (-vmax[0], -vmax[1])
        return bool(theta_in_cone_test(self.theta_v, vmax, vmin, self.soglia_zero))

    def theta_eq_max(self) -> bool:
        """``ThetaEqMax``: heading along the cone's max (false for a full or empty cone)."""
        if self._cone_is_full() or self._cone_is_empty():
            return False
        return bool(theta_eq_max_test(self.theta_v, normalize_vett(self.max_theta),
                                      self.soglia_theta_max))

    def theta_eq_phi(self) -> bool:
        """``ThetaEqPhi``: heading along phi, within the asymmetric window."""
        return bool(theta_eq_phi_test(normalize_vett(self.phi_v), self.theta_v,
                                      self.soglia_theta_eq_phi))

    def phi_in_cono(self) -> bool:
        """``PhiInCono``: phi strictly inside the cone (logged; no transition reads it)."""
        if self._cone_is_full():
            return True
        if self._cone_is_empty():
            return False
        return bool(phi_in_cone_test(self.phi_v, self.max_theta, self.min_theta))

    def decision_making(self) -> int:
        """``DecisionMaking``: guards from the last STATUS, then one transition.

        DEVIATION (DistNull): the C clears DistNull_MASK here and never sets it; the twin
        sets it when the robot is within SOGLIA_DIST_NULL px of its goal position, which
        sends Control to GOAL_REACHED (as the C does from DistToGoal) and skips the switch.
        """
        self.decisions += 1
        self.compute_v_theta()
        self.compute_v_phi()
        self.dist_to_goal = distance(self.status[:2], self.final_status[:2])
        dist_null = self.dist_to_goal < self.soglia_dist_null

        self.toucher_id = 0
        self.num_touchers = 0
        if distance(self.c1, self.c2) < self.touch_distance:
            self.num_touchers += 1
            self.toucher_id |= SECONDO
        if distance(self.c1, self.c3) < self.touch_distance:
            self.num_touchers += 1
            self.toucher_id |= TERZO

        self.compute_cono()
        guards = GrpGuards(
            theta_in_cone=self.theta_in_cono(),
            theta_eq_phi=self.theta_eq_phi(),
            theta_eq_max=self.theta_eq_max(),
            phi_in_cone=self.phi_in_cono(),
            dist_null=dist_null,
            num_touchers=self.num_touchers,
            toucher_id=self.toucher_id,
            max_theta=self.max_theta,
            min_theta=self.min_theta,
            theta=self.theta_v,
            phi=self.phi_v,
            dist_to_goal=self.dist_to_goal,
        )
        self.guardie = guards.guardie
        self.last_guards = guards
        if dist_null:
            self.control = State.GOAL_REACHED
        else:
            self.control = next_control(self.control, guards)
        return self.control
