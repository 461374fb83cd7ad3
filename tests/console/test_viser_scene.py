"""The viser scene and the overview route (no browser needed)."""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from mmteleop.console.app.scene import (
    AXIS_COLORS,
    ArmDrawing,
    Trail,
    add_marker,
    mesh_parts,
    setup_stage,
)
from mmteleop.robot_model.model import ArmModel
from tests.server.live.conftest import auth, open_live


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def test_low_poly_meshes_are_small(panda: ArmModel) -> None:
    """The collision meshes of the Panda have under 5,000 triangles in all."""
    parts = mesh_parts("panda", "collision")
    assert 0 < sum(len(p.faces) for p in parts) < 5000


def test_coarsened_meshes_keep_their_outline(panda: ArmModel) -> None:
    """Coarsening (low-poly arms) cuts the triangles to about a third and moves no
    bound of a joint's mesh by more than the grid cell; the fingers' boxes stay whole."""
    from mmteleop.console.app.scene import LOW_POLY_CELL_M, joint_meshes

    full = joint_meshes("panda", "collision")
    coarse = joint_meshes("panda", "collision", LOW_POLY_CELL_M)
    n_full = sum(len(p.faces) for _, p in full)
    n_coarse = sum(len(p.faces) for _, p in coarse)
    assert n_coarse < 0.4 * n_full
    for (j, a), (k, b) in zip(full, coarse, strict=True):
        assert j == k and len(b.faces) > 0 and b.faces.max() < len(b.vertices)
        used = b.vertices[np.unique(b.faces)]
        assert np.abs(used.min(axis=0) - a.vertices.min(axis=0)).max() < LOW_POLY_CELL_M
        assert np.abs(used.max(axis=0) - a.vertices.max(axis=0)).max() < LOW_POLY_CELL_M
    fingers = [p for p in mesh_parts("panda", "collision") if len(p.faces) <= 12]
    assert fingers  # (the hand's joint keeps them: 8 boxes of 12 faces)
    assert len(coarse[-1][1].faces) >= 12 * len(fingers)


def test_low_poly_page_hides_the_idle_background_pass(
    server: viser.ViserServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The low-poly stage carries the page script that hides viser's idle background
    quad, in an element whose image fails to load (its ``onerror`` runs the script)."""
    import html

    from mmteleop.console.app import scene

    handle = scene.hide_idle_background(server)
    assert "onerror=" in handle.content
    assert html.escape(scene.HIDE_IDLE_BACKGROUND_JS, quote=True) in handle.content
    handle.remove()
    calls: list[object] = []
    monkeypatch.setattr(scene, "hide_idle_background", calls.append)
    setup_stage(server, 1, low_poly=False)
    assert not calls
    setup_stage(server, 1, low_poly=True)
    assert calls == [server]


def test_low_poly_marker_is_three_axis_lines(server: viser.ViserServer) -> None:
    """The end-effector marker in low-poly mode is three segments from the point along
    the world's x, y, z, coloured as viser colours a frame's axes: one line node, not
    viser's frame (cylinders around a 960-triangle sphere, costly in software WebGL)."""
    m = add_marker(server, "/marker_lp", length=0.1, low_poly=True)
    assert isinstance(m, viser.LineSegmentsHandle)
    pts = np.asarray(m.points)
    assert pts.shape == (3, 2, 3)
    assert np.array_equal(pts[:, 0], np.zeros((3, 3)))
    assert np.allclose(pts[:, 1], 0.1 * np.eye(3))
    assert [tuple(c) for c in np.asarray(m.colors)[:, 0]] == list(AXIS_COLORS)
    m.position = (0.1, 0.2, 0.3)  # moved as the arm's end effector moves
    assert np.allclose(m.position, (0.1, 0.2, 0.3))
    full = add_marker(server, "/marker_full", length=0.1, low_poly=False)
    assert isinstance(full, viser.FrameHandle) and full.show_axes


def test_drawing_skips_unchanged_configurations(server: viser.ViserServer, panda: ArmModel) -> None:
    """Posing twice at the same q sends nothing the second time."""
    setup_stage(server, 1, low_poly=True)
    d = ArmDrawing(server, "t/measured", "panda", low_poly=True)
    q = np.array(panda.home)
    assert d.set_q(q) and not d.set_q(q + 1e-7) and d.set_q(q + 1e-3)
    assert d.updates == 2
    trail = Trail(server, "/t_trail", (255, 0, 0))
    trail.set(d.ee_path(np.stack([q, q + 0.1, q + 0.2])))
    trail.set(None)
    assert trail.handle is not None and not trail.handle.visible


def test_ghost_style_changes_only_when_its_basis_does(
    server: viser.ViserServer, panda: ArmModel
) -> None:
    """The ghost's colour follows what it rests on; an unchanged style sends nothing."""
    from mmteleop.console.app.scene import GHOST_STYLE

    d = ArmDrawing(server, "t3/ghost", "panda", opacity=0.35, low_poly=True)
    d.set_style(*GHOST_STYLE["own_plan"])
    assert all(m.color == GHOST_STYLE["own_plan"][0] for m in d.meshes)
    assert d.meshes[0].opacity == GHOST_STYLE["own_plan"][1]
    d.meshes[0].color = (1, 2, 3)  # if set_style sent again, this would be overwritten
    d.set_style(*GHOST_STYLE["own_plan"])
    assert d.meshes[0].color == (1, 2, 3)


def test_known_ahead_is_negative_while_the_ghost_is_unsure() -> None:
    """The basis plot: seconds of known commands ahead, or minus the time on stand-ins."""
    from mmteleop.console.agent.book import Basis, GhostBasis
    from mmteleop.console.app.viser_app import known_ahead

    assert known_ahead(Basis(GhostBasis.KNOWN, 12.5), 10.0) == pytest.approx(2.5)
    assert known_ahead(Basis(GhostBasis.OWN_PLAN, 8.0, 8.05), 10.0) == pytest.approx(-1.95)
    assert known_ahead(Basis(GhostBasis.KNOWN, None), 10.0) == 0.0


def test_ee_path_follows_forward_kinematics(server: viser.ViserServer, panda: ArmModel) -> None:
    """The end-effector path matches ``ee_pose`` plus the drawing's base offset."""
    d = ArmDrawing(server, "t2/x", "panda", base=(0.0, 1.2, 0.0), low_poly=True)
    q = np.array(panda.home)
    got = d.ee_path(q[None, :])[0]
    assert np.allclose(got, panda.ee_pose(q).translation + np.array([0.0, 1.2, 0.0]))


async def test_overview_page_and_console_links(tmp_path: Path) -> None:
    """``/`` is served without a token; console links need one; observers cannot register."""
    async with open_live(tmp_path) as lv:
        page = await lv.http.get("/")
        assert page.status_code == 200 and "mmteleop" in page.text
        assert (await lv.http.get("/static/overview.js")).status_code == 200
        assert (await lv.http.get("/overview/consoles")).status_code == 401
        body = {"console_id": "c1", "url": "http://127.0.0.1:8081"}
        r = await lv.http.post("/overview/consoles", json=body, headers=auth("c1"))
        assert r.status_code == 200
        r = await lv.http.post("/overview/consoles", json=body, headers=auth("c2"))
        assert r.status_code == 403
        r = await lv.http.post("/overview/consoles", json=body, headers=auth("viewer"))
        assert r.status_code == 403
        links = (await lv.http.get("/overview/consoles", headers=auth("viewer"))).json()
        assert links["c1"]["url"] == "http://127.0.0.1:8081"
