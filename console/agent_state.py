"""What every part of a console shares: its settings, constants and state.

:class:`AgentState` holds a console's state (set up in ``__init__``) and the queries
on it; the console's behaviour is split by concern into mixins over it --
:class:`console.agent_planning.Planner` (the operator's chunks of setpoints) and
:class:`console.agent_primary.Primary` (what a primary does for its group: roles,
fusion, arbitration in system mode) -- joined in :class:`console.agent.ConsoleAgent`,
which handles the messages and timers.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from console.behaviours import Behaviour
from console.book import Basis, CommandBook
from console.planning import PlanState
from console.roles import Role
from console.threshold import MIN_CHANGES, ThresholdRule, delay_bound, threshold_floor
from mmteleop.arbiter import GroupArbiter
from mmteleop.checks import FloatArray
from mmteleop.delays import DelayMatrix
from mmteleop.errors import ConfigError
from mmteleop.estimators import DelayEstimator, RunningMax
from mmteleop.messages import (
    BaseMessage,
    Deny,
    Grant,
    Group,
    GroupKind,
    GroupRoles,
    GroupTable,
    Queued,
    Released,
    StateSample,
)
from mmteleop.parties import NODE_ID, Outgoing
from mmteleop.probes import DelayProber
from robot_model.plant import PlantConfig


@dataclass(frozen=True)
class ConsoleConfig:
    """Settings of one console."""

    uses_method: bool = True  # False: Type 2 (no sharing, no fusion)
    k_p: float | None = None  # None: automatic (Eq. 22 upper bound; 1.2 in SM groups)
    command_period_s: float = 0.05
    chunk_s: float = 1.0  # setpoints are sent in chunks of this length
    primary_processing_s: float = 0.01  # dt_p of Eq. 23
    probe_period_s: float = 1.0
    row_period_s: float = 2.0
    predict_step_s: float = 2.0  # sampling of the trajectory sent to the node
    share_prediction_s: float = 10.0  # how often the predicted trajectory goes to the node
    passive_delay_s: float = 0.5  # downlink delay measured from a state sample this often
    active_aux_s: float = 2.0  # an auxiliary counts as active this long after its last chunk
    share_route: str = "direct"  # "direct" (console -> console) or "node" (via S)
    arbiter: str = "node"  # "primary": in MM/SS groups the primary arbitrates (§7)
    lease_s: float = 10.0  # [s] leases the primary grants in "primary" mode
    threshold: ThresholdRule = ThresholdRule.MARGIN  # how tau_T is chosen (console.threshold)
    journal: bool = False  # keep the command book's journal (audit of a virtual run)

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "threshold", ThresholdRule(self.threshold))
        except ValueError:
            choices = ", ".join(repr(r.value) for r in ThresholdRule)
            raise ConfigError(
                f"threshold must be one of {choices}, got {self.threshold!r}"
            ) from None
        if self.arbiter not in ("node", "primary"):
            raise ConfigError(f"arbiter must be 'node' or 'primary', got {self.arbiter!r}")
        if self.k_p is not None and not self.k_p > 1.0:
            raise ConfigError(f"k_p must be > 1 (Eq. 22) or None for automatic, got {self.k_p!r}")
        if self.share_route not in ("direct", "node"):
            raise ConfigError(f"share_route must be 'direct' or 'node', got {self.share_route!r}")


SM_K_P = 1.5  # automatic k_p of single-console groups (Eq. 12 margin over the uplink)
ROLES_PERIOD_S = 1.0  # [s] the primary re-evaluates roles and tau_T (Eqs. 20-22)
REQUEST_POLL_S = 0.5  # [s] how often a console without permission checks whether to ask
REST_LOOKAHEAD_S = 5.0  # [s] an SM operator is "at rest" if its intent holds this long
REST_TOL_RAD = 1e-4  # [rad] and stays this close to the arm's goal
REQUEST_RETRY_S = 10.0  # [s] ask again if no answer came (answers may take a loop delay)
SENT_MEMORY = 4096  # sequences whose send times are kept for LATE answers


class AgentState:
    """A console's state and the queries on it (see the module docstring)."""

    def __init__(
        self,
        console_id: str,
        consoles: Sequence[str],
        objects: Mapping[str, PlantConfig],
        behaviour: Behaviour | Mapping[str, Behaviour],
        *,
        config: ConsoleConfig | None = None,
        weights: Mapping[str, float] | None = None,
        sequence_starts: Sequence[float] = (0.0,),
        estimator: Callable[[], DelayEstimator] = RunningMax,
        node_id: str = NODE_ID,
    ) -> None:
        self.id = console_id
        self.consoles = tuple(consoles)
        self.objects = dict(objects)
        # One operator intent per object (arms differ in home pose and limits).
        self.behaviours: dict[str, Behaviour] = (
            dict(behaviour)
            if isinstance(behaviour, Mapping)
            else dict.fromkeys(self.objects, behaviour)
        )
        self.config = cfg = config or ConsoleConfig()
        self.weights = dict(weights or {c: 1.0 for c in self.consoles})
        self.node_id = node_id
        self.delays = DelayMatrix(self.consoles, list(self.objects), node_id, estimator=estimator)
        peers = [c for c in self.consoles if c != console_id] + list(self.objects)
        # Probes come five times faster until every link has answered enough for the
        # margin rule to bound it (console.threshold.MIN_CHANGES).
        self.prober = DelayProber(
            console_id, peers, cfg.probe_period_s, warmup_answers=MIN_CHANGES + 1
        )
        self._seq_starts = sorted(sequence_starts)
        self.table: GroupTable | None = None
        self.group: Group | None = None
        self.roles: GroupRoles | None = None
        self.holding = False
        self._requested_at: float | None = None
        # What each object is expected to run (own plan, shared intent) and its predictors.
        self.book = CommandBook(console_id, cfg.command_period_s, journal=cfg.journal)
        # The last sub-task windows: (t_start, t_end, object -> primary), newest last;
        # shared commands are taken only from the primary of the window they run in.
        self._windows: deque[tuple[float, float, dict[str, str]]] = deque(maxlen=4)
        # seq_id -> [(first index, send time)] of the chunks sent to an arm (late feedback)
        self._sent_at: dict[str, list[tuple[int, float]]] = {}
        self.latest: dict[str, StateSample] = {}
        self.counts: Counter[str] = Counter()
        self.aux_late: Counter[str] = Counter()  # primary: late auxiliary setpoints by origin
        self.arrivals: list[tuple[str, float, FloatArray]] = []  # (object, t_m, predicted q)
        # Keep arrivals only for samples taken on this grid [s] (None: every sample);
        # a scorer that reads a coarser grid spares the predictions it would drop.
        self.arrival_grid_s: float | None = None
        self.last_answer: BaseMessage | None = None  # latest grant/deny/queued/released
        self._plans: dict[str, PlanState] = {}
        self._seq_no: dict[str, int] = {}  # object -> last sequence number used
        self._stable: dict[str, tuple[str, int]] = {}  # object -> last command stamped t'_E
        self._last_sent: dict[str, tuple[str, int]] = {}  # object -> last command sent
        self.releases = 0
        self.arbiter: GroupArbiter | None = None  # §7 system mode, when primary
        self._perm_serial = 0
        self._seq_tick: dict[tuple[str, int], int] = {}
        self._own: dict[int, FloatArray] = {}
        self._aux: dict[str, dict[int, FloatArray]] = defaultdict(dict)
        self._aux_seen: dict[str, float] = {}
        self._joined: set[str] = set()
        self._sent_tick: int | None = None
        self._fused_no = 0
        self._fq: FloatArray | None = None  # last fused setpoint sent, and its rate
        self._fv: FloatArray | None = None
        self._fq_tick = -1
        self._next_wake = 0.0
        self._next_row = 0.0
        self._last_roles_sent = -math.inf
        self._next_roles = 0.0
        self._next_share = 0.0
        self._next_passive: dict[str, float] = {}

    @property
    def role(self) -> Role:
        """This console's role in its group now."""
        g = self.group
        if g is None:
            return Role.MONITOR
        if g.group_kind is not GroupKind.MM_SS or g.primary == self.id:
            return Role.PRIMARY
        if self.roles is None:
            return Role.OBSERVER  # no announcement yet: may not command
        return Role.AUXILIARY if self.roles.roles.get(self.id) == "auxiliary" else Role.OBSERVER

    @property
    def object_id(self) -> str | None:
        """The object this console predicts and commands (its group's first)."""
        return self.group.objects[0] if self.group else None

    def predicted_now(self, t: float, shadow: bool = False) -> FloatArray | None:
        """Predicted-now joint angles of the group's object (None before any sample)."""
        obj = self.object_id
        if obj is None or obj not in self.book:
            return None
        p = self.book.shadow(obj) if shadow else self.book.predictor(obj)
        m = p.last_measurement
        if m is None or t < m.t_m:
            return None
        return p.state_at(t)[0]

    @property
    def sole_commander(self) -> bool:
        """Whether no other console can command this console's object (SM group or the
        primary): a tick it sent nothing for runs nothing."""
        g = self.group
        return g is not None and (g.group_kind is not GroupKind.MM_SS or g.primary == self.id)

    def basis(self, now: float) -> Basis:
        """What the predicted-now ghost of the group's object rests on at ``now``."""
        return self.book.basis(self.object_id, now, sole=self.sole_commander)

    def tau_T(self, obj: str | None = None) -> float | None:
        """The delay threshold this console uses now [s] (None: not known yet)."""
        g = self.group
        obj = obj or self.object_id
        if g is None or obj is None:
            return None
        if g.group_kind is GroupKind.MM_SS and self.config.uses_method:
            return self.roles.tau_T_s if self.roles else None  # the primary's (Eqs. 21, 23)
        # Single-console group, or a Type 2 console using its own uplink (Eq. 12).
        tau_u = self.delays.get(self.id, obj)
        floor = None if tau_u is None else self._floor(obj, tau_u)
        if tau_u is None or floor is None:
            return None
        return max((self.config.k_p or SM_K_P) * tau_u, floor)

    def next_timer(self) -> float:
        return self._next_wake

    def _is_primary_mm(self) -> bool:
        g = self.group
        return g is not None and g.group_kind is GroupKind.MM_SS and g.primary == self.id

    def _fuses(self) -> bool:
        return self._is_primary_mm() and self.config.uses_method and self.holding

    def _commanded(self) -> tuple[str, ...]:
        """Objects this console plans for: all of an SM/MS group, the one of an MM/SS."""
        g = self.group
        if g is None:
            return ()
        return tuple(g.objects) if g.group_kind is not GroupKind.MM_SS else tuple(g.objects[:1])

    def _lead(self, tau_T: float) -> float | None:
        """How long before its ``t_e`` a tick is sent (Eqs. 12, 23).

        The primary sends tick ``k`` at ``t_e - tau_T``. An auxiliary's tick must be at
        the primary by then, so that the primary fuses it at once and every auxiliary
        (``tau_p^q < tau_T``, Eq. 20) holds the fused tick before it runs: Eq. 23's
        "planned send time to the primary" is the time it reaches the primary, and the
        auxiliary sends that much earlier again, by a bound of its link to the primary.
        """
        g = self.group
        if not (self.role is Role.AUXILIARY and self.config.uses_method and g and g.primary):
            return tau_T
        link = self._bound(g.primary)
        return None if link is None else tau_T + self.config.primary_processing_s + link

    def _bound(self, dst: str) -> float | None:
        """An upper bound of this console's delay to ``dst`` [s]: the estimate under the
        paper's rule, :func:`~console.threshold.delay_bound` under the margin rule
        (``None``: not measured, or too few changes seen to bound it yet)."""
        d = self.delays
        est = d.get(self.id, dst)
        if est is None or self.config.threshold is ThresholdRule.PAPER:
            return est
        if d.drift_samples(self.id, dst) < MIN_CHANGES:
            return None
        return delay_bound(est, d.recent(self.id, dst), d.drift(self.id, dst))

    def _fusion_reach(self, *, bound: bool = True) -> float | None:
        """How long before its ``t_e`` the primary must send a fused tick at the latest
        [s]: it must reach the arm and every auxiliary (Eq. 20) before it runs (by the
        delay bounds; with ``bound=False`` by the estimates)."""
        obj, roles = self.object_id, self.roles
        if obj is None or roles is None:
            return None
        auxiliaries = [c for c, r in roles.roles.items() if r == Role.AUXILIARY.value]
        delay = self._bound if bound else (lambda c: self.delays.get(self.id, c))
        reach = [b for c in [obj, *auxiliaries] if (b := delay(c)) is not None]
        return max(reach) if reach else None

    def _reach(self, obj: str, lead: float) -> float:
        """How long before its ``t_e`` a planned tick must at least be on its way [s].

        An own stream whose next tick is closer to its ``t_e`` than this restarts from
        the next tick it can still send in time. One that is only behind its planned
        send times (``tau_T`` rose) goes on without a gap: the gap would leave the arm
        holding while the other consoles still expect the commands they were sent for
        it. So this is the *estimate* of the slowest link the tick must cross, not its
        bound: a tick sent between the two very likely still arrives in time.
        """
        g = self.group
        if g is not None and g.group_kind is GroupKind.MM_SS and self.config.uses_method:
            if g.primary == self.id:
                return self._fusion_reach(bound=False) or lead
            # An auxiliary: its tick must be at the primary by the primary's planned
            # send time; a period of slack absorbs a timer that fires a little late.
            return lead - self.config.command_period_s
        return self.delays.get(self.id, obj) or lead

    def _floor(self, obj: str, tau_u: float) -> float | None:
        """The threshold rule's lowest ``tau_T`` for the uplink to ``obj`` [s] (``None``:
        the margin rule has too few changes of that link to bound it yet)."""
        d = self.delays
        if self.config.threshold is ThresholdRule.MARGIN and (
            d.drift_samples(self.id, obj) < MIN_CHANGES
        ):
            return None
        return threshold_floor(
            self.config.threshold, tau_u, d.recent(self.id, obj), d.drift(self.id, obj)
        )

    def _note_sent(self, seq_id: str, first_index: int, now: float) -> None:
        """Remember when a chunk went to an arm (a LATE answer then measures its delay)."""
        chunks = self._sent_at.get(seq_id)
        if chunks is None:
            if len(self._sent_at) >= SENT_MEMORY:
                del self._sent_at[next(iter(self._sent_at))]
            chunks = self._sent_at[seq_id] = []
        chunks.append((first_index, now))

    def _sent_time(self, seq_id: str | None, index: int | None) -> float | None:
        """When the setpoint ``(seq_id, index)`` went out (``None``: not known)."""
        chunks = self._sent_at.get(seq_id) if seq_id is not None else None
        if not chunks:
            return None
        if index is None:
            return chunks[0][1]
        best = None
        for first, t in chunks:
            if first <= index:
                best = t
        return best

    def _window_primary(self, obj: str, t_e: float) -> str | None:
        """The primary of ``obj`` in the sub-task window that contains ``t_e``."""
        for t0, t1, primaries in reversed(self._windows):
            if t0 <= t_e < t1:
                return primaries.get(obj)
        return None

    def _on_answer(self, msg: Grant | Queued | Deny | Released, now: float) -> list[Outgoing]:
        """Take a grant/queued/deny/released answer (the console's message handler)."""
        raise NotImplementedError  # defined by ConsoleAgent
