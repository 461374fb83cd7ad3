"""The console's GUI panel in viser: target, permission, safety, status, plots.

The panel holds the operator's *target* (joint angles) and shows what the app
tells it; it does not talk to the network. Its callbacks run on viser's worker
threads: they only update the target (under a lock) and call the app's
``on_action(name)`` hook, which hands the action to the client's event loop.

The "Command object" dropdown (shown only when the group lets the console command
several objects, SM/MS) calls the app's ``on_select(object_id)`` hook; the app then
calls :meth:`ConsolePanel.select` with that object's arm, which rebuilds the joint
sliders and moves the gizmo.

Buttons and their action names: "Request control" (``request``), "Release"
(``release``), "Plan" (``plan``), "Send" (``send``), "Target = measured"
(``reset_target``), "E-STOP" (``estop``), "Reset e-stop" (``reset_estop``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import viser
import viser.uplot

from mmteleop.checks import FloatArray
from mmteleop.console.app.ik import solve_ik
from mmteleop.robot_model.model import ArmModel

ACTIONS = ("request", "release", "plan", "send", "reset_target", "estop", "reset_estop")
ACTION_LABELS = {
    "request": "Request control",
    "release": "Release",
    "plan": "Plan",
    "send": "Send",
    "reset_target": "Target = measured",
    "estop": "E-STOP",
    "reset_estop": "Reset e-stop",
}
ROLE_COLOURS = {
    "primary": "#1971c2",
    "auxiliary": "#2f9e44",
    "observer": "#e8590c",
    "monitor": "#868e96",
}


@dataclass
class PanelView:
    """What the app shows in the panel (one refresh)."""

    console_id: str
    role: str
    group: str
    holding: bool
    may_request: bool
    may_release: bool
    may_send: bool
    may_edit: bool
    answer: str
    status_md: str
    estop: str | None
    ended: str | None = None  # "session ended at T s" once the session has ended


def _series(label: str, stroke: str) -> viser.uplot.Series:
    return viser.uplot.Series(label=label, stroke=stroke, width=2)


# The plots' x values are session seconds, not Unix time: uPlot would print them as
# dates ("1/1/70 12:01") with its default temporal x scale.
SESSION_X: dict[str, viser.uplot.Scale] = {"x": {"time": False}}


def _axes(y_label: str) -> tuple[viser.uplot.Axis, viser.uplot.Axis]:
    return ({"label": "session time [s]"}, {"label": y_label})


PLOT_HELP = (
    "*E*: the ghost's prediction minus the arm as measured, at the measurement's time "
    "(signed mean over the joints, and its absolute value |E|). *tau_u*: delay to the arm, "
    "*tau_d*: delay back, *tau_node*: to the mediation node, *tau_T*: how far ahead of its "
    "execution a command is sent (Eqs. 12, 21). The ghost plot: how far past now the "
    "commands the ghost rests on are known (below 0: it has rested on stand-ins that long)."
)


class ConsolePanel:
    """The GUI of one console (see module doc)."""

    def __init__(
        self,
        server: viser.ViserServer,
        console_id: str,
        arm: ArmModel,
        on_action: Callable[[str], None],
        *,
        ee_world: Callable[[FloatArray], pin.SE3],
        base: FloatArray,
        object_id: str | None = None,
        on_select: Callable[[str], None] | None = None,
    ) -> None:
        self.server = server
        self.object_id = object_id  # the object the target is for (None: not known yet)
        self.on_select = on_select
        self.arm = arm
        self.on_action = on_action
        self._ee_world = ee_world
        self._base = np.asarray(base, dtype=np.float64)
        self._lock = threading.Lock()
        self._target = np.array(arm.home, dtype=np.float64)
        self.target_version = 0  # bumped on every change (the app redraws the target ghost)
        gui = server.gui
        server.gui.configure_theme(show_logo=False, show_share_button=False)
        server.gui.main_panel.dock_right()
        self.title = gui.add_markdown(f"## Console {console_id}")
        self.badge = gui.add_html(self._badge_html("monitor", "-", False))
        # Every click is acknowledged at once, before the node answers (which takes a
        # loop of the delays): the operator sees the page heard it.
        self.ack = gui.add_markdown("*no action yet*")
        self._clicks = 0
        with gui.add_folder("Permission"):
            self.request_btn = gui.add_button("Request control", icon=viser.Icon.HAND_STOP)
            self.release_btn = gui.add_button("Release", disabled=True)
            self.answer = gui.add_markdown("node: *no request yet*")
        with gui.add_folder("Target"):
            first = object_id or "-"
            self.object_dd = gui.add_dropdown(
                "Command object", options=(first,), initial_value=first, visible=False
            )
            self.joints = gui.add_folder("Joints")
            self.sliders = self._add_sliders(arm)
            self.ik_status = gui.add_markdown("drag the gizmo to move the end effector (IK)")
            self.reset_btn = gui.add_button("Target = measured")
            self.plan_btn = gui.add_button("Plan")
            self.send_btn = gui.add_button("Send", disabled=True, color="blue")
        with gui.add_folder("Safety"):
            self.estop_btn = gui.add_button("E-STOP", color="red", icon=viser.Icon.ALERT_OCTAGON)
            self.reset_estop_btn = gui.add_button("Reset e-stop")
            self.estop_md = gui.add_markdown("e-stop: released")
        with gui.add_folder("Status"):
            self.status = gui.add_markdown("connecting ...")
        with gui.add_folder("Plots", expand_by_default=True):
            empty = (np.zeros(0), np.zeros(0), np.zeros(0))
            self.err_plot = gui.add_uplot(
                empty,
                (
                    viser.uplot.Series(label="t_m (session) [s]"),
                    _series("E signed", "#1971c2"),
                    _series("|E|", "#e8590c"),
                ),
                title="prediction error at arrival [mdeg]",
                scales=SESSION_X,
                axes=_axes("mdeg"),
                aspect=2.0,
            )
            self.delay_plot = gui.add_uplot(
                (np.zeros(0),) * 5,
                (
                    viser.uplot.Series(label="t [s]"),
                    _series("tau_u", "#1971c2"),
                    _series("tau_d", "#2f9e44"),
                    _series("tau_node", "#868e96"),
                    _series("tau_T", "#e8590c"),
                ),
                title="delays [s]",
                scales=SESSION_X,
                axes=_axes("s"),
                aspect=2.0,
            )
            self.basis_plot = gui.add_uplot(
                (np.zeros(0),) * 2,
                (
                    viser.uplot.Series(label="t [s]"),
                    _series("known ahead", "#1971c2"),
                ),
                title="ghost: commands known ahead [s] (below 0: unsure for that long)",
                scales=SESSION_X,
                axes=_axes("s"),
                aspect=2.0,
            )
            self.plot_help = gui.add_markdown(PLOT_HELP)
        self.gizmo = server.scene.add_transform_controls(
            "/target_gizmo", scale=0.2, depth_test=False, disable_sliders=True
        )
        self.object_dd.on_update(self._on_dropdown)
        self.gizmo.on_update(self._on_gizmo)
        buttons = {
            "request": self.request_btn,
            "release": self.release_btn,
            "plan": self.plan_btn,
            "send": self.send_btn,
            "reset_target": self.reset_btn,
            "estop": self.estop_btn,
            "reset_estop": self.reset_estop_btn,
        }
        for name, btn in buttons.items():
            btn.on_click(self._clicker(name))
        self._place_gizmo()

    def _add_sliders(self, arm: ArmModel) -> list[viser.GuiSliderHandle[float]]:
        lo, hi = arm.limits.lower, arm.limits.upper
        with self.joints:
            sliders = [
                self.server.gui.add_slider(
                    name,
                    min=float(lo[i]),
                    max=float(hi[i]),
                    step=1e-3,
                    initial_value=float(np.clip(arm.home[i], lo[i], hi[i])),
                )
                for i, name in enumerate(arm.joint_names)
            ]
        for s in sliders:
            s.on_update(self._on_slider)
        return sliders

    # -- the commanded object ---------------------------------------------------------------
    def set_objects(self, objects: tuple[str, ...]) -> None:
        """The objects the console may command now (the dropdown shows only for several)."""
        if len(objects) > 1 and tuple(self.object_dd.options) != objects:
            self.object_dd.options = objects
        options = self.object_dd.options
        if self.object_id in options and self.object_dd.value != self.object_id:
            self.object_dd.value = self.object_id  # type: ignore[misc]  # client=None
        _set(self.object_dd, "visible", len(objects) > 1)

    def _on_dropdown(self, event: viser.GuiEvent) -> None:
        if event.client is None or self.on_select is None:
            return  # set by the program
        value = str(self.object_dd.value)
        if value != self.object_id:
            self.on_select(value)

    def select(
        self,
        object_id: str,
        arm: ArmModel,
        q: FloatArray,
        *,
        ee_world: Callable[[FloatArray], pin.SE3],
        base: FloatArray,
    ) -> None:
        """Command ``object_id`` (arm ``arm``) from target ``q``: new sliders, gizmo moved."""
        qa = np.clip(np.asarray(q, dtype=np.float64), arm.limits.lower, arm.limits.upper)
        with self._lock:
            old = self.sliders
            rebuild = arm is not self.arm
            self.object_id = object_id
            self.arm = arm
            self._ee_world = ee_world
            self._base = np.asarray(base, dtype=np.float64)
            self._target = qa
            self.target_version += 1
        if rebuild:
            for s in old:
                s.remove()
            self.sliders = self._add_sliders(arm)
        self.set_target(qa)
        if self.object_dd.value != object_id and object_id in self.object_dd.options:
            self.object_dd.value = object_id  # type: ignore[misc]

    def command(self) -> tuple[str | None, FloatArray]:
        """The object and the target for it, read together (for "Plan" and "Send")."""
        with self._lock:
            return self.object_id, self._target.copy()

    def _clicker(self, name: str) -> Callable[[viser.GuiEvent], None]:
        def click(_event: viser.GuiEvent) -> None:
            self._clicks += 1
            self.ack.content = f"pressed **{ACTION_LABELS[name]}** (#{self._clicks})"
            self.on_action(name)

        return click

    # -- target ---------------------------------------------------------------------------
    @property
    def target(self) -> FloatArray:
        with self._lock:
            return self._target.copy()

    def set_target(self, q: FloatArray, *, move_gizmo: bool = True) -> None:
        """Set the target (sliders and gizmo follow)."""
        qa = np.clip(np.asarray(q, dtype=np.float64), self.arm.limits.lower, self.arm.limits.upper)
        with self._lock:
            self._target = qa
            self.target_version += 1
        for s, v in zip(self.sliders, qa, strict=True):
            s.value = float(v)  # type: ignore[misc]  # callbacks see client=None, ignore it
        if move_gizmo:
            self._place_gizmo()

    def _place_gizmo(self) -> None:
        m = self._ee_world(self.target)
        self.gizmo.position = np.array(m.translation)
        x, y, z, w = pin.Quaternion(m.rotation).coeffs()
        self.gizmo.wxyz = np.array([w, x, y, z])

    def _on_slider(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return  # set by the program
        q = np.array([s.value for s in self.sliders], dtype=np.float64)
        with self._lock:
            if len(q) != len(self._target):
                return  # a slider of the arm just replaced
            self._target = q
            self.target_version += 1
        self._place_gizmo()

    def _on_gizmo(self, event: viser.TransformControlsEvent) -> None:
        if event.client is None:
            return
        w, x, y, z = self.gizmo.wxyz
        goal = pin.SE3(
            pin.Quaternion(w, x, y, z).toRotationMatrix(),
            np.asarray(self.gizmo.position) - self._base,
        )
        res = solve_ik(self.arm, self.target, goal)
        self.ik_status.content = (
            f"IK: {res.position_error_m * 1e3:.1f} mm, {np.degrees(res.rotation_error_rad):.1f} deg"
            f" off after {res.iterations} iterations" + ("" if res.converged else " (unreachable)")
        )
        self.set_target(res.q, move_gizmo=False)

    # -- what the app shows -------------------------------------------------------------------
    @staticmethod
    def _badge_html(role: str, group: str, holding: bool, ended: str | None = None) -> str:
        colour = ROLE_COLOURS.get(role, "#868e96")
        hold = " &middot; <b>holding control</b>" if holding else ""
        if ended is not None:
            hold = f' &middot; <b style="color:#c92a2a">{ended}</b>'

        return (
            f'<div data-testid="role-badge" style="padding:4px 8px">'
            f'<span style="background:{colour};color:white;border-radius:4px;padding:2px 8px">'
            f"{role}</span> group <b>{group}</b>{hold}</div>"
        )

    def show(self, v: PanelView) -> None:
        """Refresh badges, texts and which controls are enabled."""
        badge = self._badge_html(v.role, v.group, v.holding, v.ended)
        if self.badge.content != badge:
            self.badge.content = badge
        _set(self.answer, "content", v.answer)
        _set(self.status, "content", v.status_md)
        _set(
            self.estop_md,
            "content",
            f"e-stop: **latched**, {v.estop}" if v.estop else "e-stop: released",
        )
        _set(self.request_btn, "disabled", not v.may_request)
        _set(self.release_btn, "disabled", not v.may_release)
        _set(self.send_btn, "disabled", not v.may_send)
        _set(self.plan_btn, "disabled", not v.may_edit)
        _set(self.reset_btn, "disabled", not v.may_edit)
        _set(self.reset_estop_btn, "disabled", v.estop is None)
        for s in self.sliders:
            _set(s, "disabled", not v.may_edit)
        _set(self.gizmo, "visible", v.may_edit)

    def plot(self, errors: np.ndarray, delays: np.ndarray, basis: np.ndarray | None = None) -> None:
        """Errors ``(n, 3)``: t_m, signed, abs [mdeg]; delays ``(m, 5)``: t, u, d, node,
        tau_T; basis ``(k, 2)``: t, how far ahead of t the commands are known [s]
        (negative: for how long the ghost has rested on stand-ins)."""
        if len(errors):
            self.err_plot.data = tuple(np.ascontiguousarray(errors[:, i]) for i in range(3))
        if len(delays):
            self.delay_plot.data = tuple(np.ascontiguousarray(delays[:, i]) for i in range(5))
        if basis is not None and len(basis):
            self.basis_plot.data = tuple(np.ascontiguousarray(basis[:, i]) for i in range(2))


def _set(handle: object, attr: str, value: object) -> None:
    """Assign only on change (each assignment is a message to every browser)."""
    if getattr(handle, attr) != value:
        setattr(handle, attr, value)
