"""A console's settings, and the constants of its timing and permission rules."""

from __future__ import annotations

from dataclasses import dataclass

from mmteleop.errors import ConfigError
from mmteleop.method import ArbiterMode, ShareRoute, ThresholdRule

__all__ = [
    "DENY_BACKOFF_S",
    "REQUEST_POLL_S",
    "REQUEST_RETRY_S",
    "REST_LOOKAHEAD_S",
    "REST_TOL_RAD",
    "ROLES_PERIOD_S",
    "SENT_INDEX_MEMORY",
    "SENT_KEEP_S",
    "SENT_MEMORY",
    "SM_K_P",
    "AgentSettings",
]


@dataclass(frozen=True)
class AgentSettings:
    """Settings of one console agent (the scenario's method section, per console)."""

    uses_method: bool = True  # False: Type 2 (no sharing, no fusion)
    k_p: float | None = None  # None: automatic (Eq. 22 upper bound; SM_K_P in SM groups)
    command_period_s: float = 0.05
    chunk_s: float = 1.0  # setpoints are sent in chunks of this length
    primary_processing_s: float = 0.01  # dt_p of Eq. 23
    probe_period_s: float = 1.0
    row_period_s: float = 2.0
    predict_step_s: float = 2.0  # sampling of the trajectory sent to the node
    share_prediction_s: float = 10.0  # how often the predicted trajectory goes to the node
    passive_delay_s: float = 0.5  # downlink delay measured from a state sample this often
    active_aux_s: float = 2.0  # an auxiliary counts as active this long after its last chunk
    share_route: ShareRoute = ShareRoute.DIRECT
    arbiter: ArbiterMode = ArbiterMode.NODE
    lease_s: float = 10.0  # [s] leases the primary grants in system mode
    # how tau_T is chosen (mmteleop.console.rules.threshold)
    threshold: ThresholdRule = ThresholdRule.MARGIN
    journal: bool = False  # keep the command book's journal (audit of a virtual run)
    copies: int = 1  # critical messages are sent this many times (mmteleop.redundancy)
    sample_period_s: float = 0.05  # [s] the arms measure and send their state this often

    def __post_init__(self) -> None:
        for name, enum in (
            ("threshold", ThresholdRule),
            ("arbiter", ArbiterMode),
            ("share_route", ShareRoute),
        ):
            try:
                object.__setattr__(self, name, enum(getattr(self, name)))
            except ValueError:
                choices = ", ".join(repr(r.value) for r in enum)
                raise ConfigError(
                    f"{name} must be one of {choices}, got {getattr(self, name)!r}"
                ) from None
        if isinstance(self.copies, bool) or not isinstance(self.copies, int) or self.copies < 1:
            raise ConfigError(f"copies must be an integer >= 1, got {self.copies!r}")
        if self.share_route is ShareRoute.FASTEST:
            object.__setattr__(self, "share_route", ShareRoute.DIRECT)
        if self.k_p is not None and not self.k_p > 1.0:
            raise ConfigError(f"k_p must be > 1 (Eq. 22) or None for automatic, got {self.k_p!r}")


SM_K_P = 1.5  # automatic k_p of single-console groups (Eq. 12 margin over the uplink)
ROLES_PERIOD_S = 1.0  # [s] the primary re-evaluates roles and tau_T (Eqs. 20-22)
REQUEST_POLL_S = 0.5  # [s] how often a console without permission checks whether to ask
REST_LOOKAHEAD_S = 5.0  # [s] an SM operator is "at rest" if its intent holds this long
REST_TOL_RAD = 1e-4  # [rad] and stays this close to the arm's goal
REQUEST_RETRY_S = 10.0  # [s] ask again if no answer came (answers may take a loop delay)
DENY_BACKOFF_S = 3.0  # [s] a deny pushes the next ask this much past REQUEST_RETRY_S
SENT_MEMORY = 4096  # sequences whose send times and ticks are kept (LATE answers, refusals)
SENT_KEEP_S = 300.0  # [s] a sequence last sent longer ago is forgotten (answers take round trips)
SENT_INDEX_MEMORY = 6000  # setpoints of one sequence kept (5 min at 20 Hz), the latest
