"""Is the fast predictor's linear law valid over its segments? Torque and joint limits.

:class:`~mmteleop.robot_model.predictor.FastPredictor` jumps from event to event with the
closed loop's linear error dynamics, which hold while the controller torque stays
inside the effort limits and the joints inside their limits. Each segment's start
(where the acceleration jumps) is checked here with the nominal model's RNEA (the
numba chain kernel, or Pinocchio for an arm that is not a serial revolute chain);
a prediction that crosses an infeasible segment is not linear.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from mmteleop.robot_model import controller as ctl
from mmteleop.robot_model.chain import Chain, chain_arrays
from mmteleop.robot_model.chain_kernels import rnea_many_kernel
from mmteleop.robot_model.dynamics import Dynamics
from mmteleop.robot_model.model import ArmModel
from mmteleop.robot_model.predictor_data import Segments

__all__ = ["Feasibility"]


class Feasibility:
    """Checks segments of a :class:`~mmteleop.robot_model.predictor_data.Segments` once each.

    Args:
        arm: the arm (its limits).
        nominal: the console's nominal dynamics.
        gains: the controller's gains.
        check_limits: False: every segment counts as feasible (cheap shadow predictors).
    """

    def __init__(
        self, arm: ArmModel, nominal: Dynamics, gains: ctl.Gains, *, check_limits: bool
    ) -> None:
        self.arm = arm
        self.nominal = nominal
        self.check_limits = check_limits
        self._gains = gains
        self._data = nominal.model.createData()
        try:  # batch RNEA in numba where the arm allows it
            self._chain: Chain | None = chain_arrays(nominal.model)
        except ValueError:
            self._chain = None

    def check(self, seg: Segments, lo: int, hi: int) -> None:
        """Set ``seg.feasible`` of segments ``lo..hi-1`` not yet checked (1 or 0)."""
        todo = lo + np.flatnonzero(seg.feasible[lo:hi] < 0)
        if not todo.size:
            return
        if not self.check_limits:
            seg.feasible[todo] = 1
            return
        g, lim, nom = self._gains, self.arm.limits, self.nominal
        z = seg.z[todo]
        q = seg.r[todo] + z[:, 0]
        v = seg.s[todo] + z[:, 1]
        a = -g.kp * z[:, 0] - g.kd * z[:, 1] + g.ki * z[:, 2]
        if self._chain is not None:
            tau = rnea_many_kernel(
                self._chain.table,
                self._chain.gravity,
                np.ascontiguousarray(q),
                np.ascontiguousarray(v),
                np.ascontiguousarray(a),
            )
        else:
            tau = np.empty_like(q)
            for i in range(todo.size):
                tau[i] = pin.rnea(nom.model, self._data, q[i], v[i], a[i])
        tau += nom.viscous * v + nom.coulomb * np.tanh(v / ctl.COULOMB_EPS)
        ok = (np.abs(tau) <= lim.effort).all(axis=1)
        ok &= ((q >= lim.lower) & (q <= lim.upper)).all(axis=1)
        seg.feasible[todo] = ok
