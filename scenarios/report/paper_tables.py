"""The paper's Tables 1 and 2, transcribed as data (docs/method.md, "The paper's
experiments").

Delays in seconds; ``fluct`` is the paper's "(2)" (a base delay with a random
fluctuation of that size). Errors in mdeg (1e-3 degree), signed as in the paper.
``tau_c_s`` gives the delay to c1, c2, c3 in that order, ``None`` for the console
itself. Table 2 (groups 6 and 7) gives only conditions: the paper shows those
runs as figures (its Figs. 8 and 9), so their result fields are ``None``.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

from mmteleop.errors import ConfigError

__all__ = ["PAPER_GROUPS", "PAPER_ROWS", "TABLE1_GROUPS", "TABLE2_GROUPS", "PaperRow", "paper_row"]


@dataclass(frozen=True)
class PaperRow:
    """One console's row of Table 1 or 2.

    Attributes:
        group: Experiment group, 1-7.
        console: ``"c1"``, ``"c2"`` or ``"c3"``.
        r_text: The delay ratio as printed (``"5:9"``), ``None`` if not given.
        tau_u_s: Uplink base delay [s].
        tau_d_s: Downlink base delay [s].
        loop_fluct_s: Fluctuation of up- and downlink [s].
        tau_c_s: Delay to c1, c2, c3 [s] (``None`` for itself).
        tau_c_fluct_s: Fluctuation of the console links [s].
        uses_method: False for Table 2's non-sharing console.
        e_mdeg: Mean signed error ``E``.
        e_ma_mdeg: ``E_ma`` in the periods of c1, c2, c3 as primary.
        e_p_mdeg: Peak error ``E_p``.
        t_p_s: Mean settle time of the peaks [s] (given for group 5 only).
    """

    group: int
    console: str
    r_text: str | None
    tau_u_s: float
    tau_d_s: float
    loop_fluct_s: float
    tau_c_s: tuple[float | None, float | None, float | None]
    tau_c_fluct_s: float
    uses_method: bool = True
    e_mdeg: float | None = None
    e_ma_mdeg: tuple[float, float, float] | None = None
    e_p_mdeg: float | None = None
    t_p_s: float | None = None

    @property
    def r(self) -> float | None:
        """The printed ratio as a number (``"5:9"`` -> 0.556), ``None`` if not given."""
        if self.r_text is None:
            return None
        num, _, den = self.r_text.partition(":")
        return float(Fraction(int(num), int(den or 1)))

    @property
    def r_config(self) -> float:
        """``R`` from the configured delays: mean ``tau_c`` to the others / loop."""
        others = [t for t in self.tau_c_s if t is not None]
        return sum(others) / len(others) / (self.tau_u_s + self.tau_d_s)


_: None = None  # "-" in the paper: the console itself
PAPER_ROWS: tuple[PaperRow, ...] = (
    # Table 1, Type 1: every console uses the method.
    PaperRow(1, "c1", "0", 2.75, 6, 2, (_, 0, 0), 0.2, True, 2.77, (2.79, 2.81, 2.71), 24.4),
    PaperRow(1, "c2", "0", 2.75, 6, 2, (0, _, 0), 0.2, True, 2.66, (2.66, 2.66, 2.66), 24.2),
    PaperRow(1, "c3", "0", 2.75, 6, 2, (0, 0, _), 0.2, True, 3.72, (3.91, 3.13, 4.13), 2326.1),
    PaperRow(2, "c1", "0", 6, 11, 2, (_, 0, 0), 0.2, True, 2.59, (2.58, 2.59, 2.60), 24.7),
    PaperRow(2, "c2", "0", 6, 11, 2, (0, _, 0), 0.2, True, 2.70, (2.71, 2.65, 2.74), 23.6),
    PaperRow(2, "c3", "0", 6, 11, 2, (0, 0, _), 0.2, True, 5.51, (5.48, 5.50, 5.56), 763.2),
    PaperRow(3, "c1", "1:6", 6, 11, 2, (_, 3, 3), 0.5, True, 2.58, (2.63, 2.66, 2.65), 22.5),
    PaperRow(3, "c2", "1:6", 6, 11, 2, (3, _, 0), 0.5, True, 3.13, (3.15, 3.11, 3.13), 23.1),
    PaperRow(3, "c3", "1:6", 6, 11, 2, (3, 0, _), 0.5, True, 1.29, (1.33, 1.31, 1.23), 311.8),
    PaperRow(4, "c1", "1:6", 2.75, 6, 2, (_, 3, 6), 0.5, True, 2.99, (2.90, 3.01, 3.06), 24.6),
    PaperRow(4, "c2", "1:3", 6, 11, 2, (3, _, 10), 0.5, True, 2.61, (2.61, 2.53, 2.69), 22.5),
    PaperRow(4, "c3", "5:9", 11, 15.5, 2, (6, 10, _), 0.5, True, 2.73, (2.77, 2.82, 2.60), 240.4),
    PaperRow(
        5, "c1", "5:9", 6, 11, 2, (_, 10, 15), 0.5, True, -7.63, (-7.45, -7.70, -7.74), 794.6, 5.36
    ),
    PaperRow(
        5, "c2", "5:6", 6, 11, 2, (10, _, 20), 0.5, True, -2.35, (-2.41, -2.21, -2.43), 1555.6, 6.71
    ),
    PaperRow(
        5, "c3", "10:9", 6, 11, 2, (15, 20, _), 0.5, True, 2.72, (2.79, 2.85, 2.52), 362.5, 10.4
    ),
    # Table 2, Type 2: group 4's delays; group 6 without c3 sharing, group 7 without c2.
    PaperRow(6, "c1", None, 2.75, 6, 2, (_, 3, 6), 0.5),
    PaperRow(6, "c2", None, 6, 11, 2, (3, _, 10), 0.5),
    PaperRow(6, "c3", None, 11, 15.5, 2, (6, 10, _), 0.5, uses_method=False),
    PaperRow(7, "c1", None, 2.75, 6, 2, (_, 3, 6), 0.5),
    PaperRow(7, "c2", None, 6, 11, 2, (3, _, 10), 0.5, uses_method=False),
    PaperRow(7, "c3", None, 11, 15.5, 2, (6, 10, _), 0.5),
)

TABLE1_GROUPS = (1, 2, 3, 4, 5)
TABLE2_GROUPS = (6, 7)
PAPER_GROUPS = TABLE1_GROUPS + TABLE2_GROUPS


def paper_row(group: int, console: str) -> PaperRow:
    """The row of ``console`` in ``group``.

    Raises:
        ConfigError: No such row.
    """
    for row in PAPER_ROWS:
        if row.group == group and row.console == console:
            return row
    raise ConfigError(f"the paper has no row for group {group}, console {console}")
