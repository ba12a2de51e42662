"""What a slider move sends to the browsers (no browser): the viser messages the server broadcasts,
counted by :class:`hcviz.app.viser_adapter.MessageCounter` on the real app of a real recording.

A move sends only what it changed: a final region that stays as it was sends nothing, a changed one
is updated in place (no node removed and added again), and the scene after any move shows exactly
the analysis' regions."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import viser
from shapely.geometry import Point

from hcviz.app.scene import ROOT
from hcviz.app.scene_geometry import polygon_triangles
from hcviz.app.scene_regions import MAX_PER_REGION
from hcviz.app.server import AppHandle, build_app
from hcviz.app.viser_adapter import MessageCounter, SentMessage, set_props
from hcviz_testkit.app_fixtures import ObservedSource, synthetic_recording_with_store

SCENE_PER_REGION = 4
"""The bound: scene messages per final region a move changes (its fill's geometry and colour in one
message, its outline, its label's text; its visibility or its label's position when it takes the
nodes another region showed)."""
GUI_MAX = 6
"""The bound on the GUI messages of a move (the slider's value, the metrics, the region lists)."""
TAU_P = "reasoning.tau_p"


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AppHandle]:
    tmp = tmp_path_factory.mktemp("messages")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    handle = build_app(ObservedSource(synthetic_recording_with_store(tmp / "rec.mcap", 240, seed=0)), server)
    assert handle.wait_until_processed(60)
    assert handle.state.wait_idle(30)
    yield handle
    handle.stop()


@pytest.fixture
def counter(app: AppHandle) -> Iterator[MessageCounter]:
    with MessageCounter(app.server) as c:
        yield c


def regions(app: AppHandle) -> dict[str, tuple[bytes, str]]:
    """Final region id → (its polygon's WKB, its label) of the current analysis."""
    a = app.state.analysis
    assert a is not None
    return {
        str(r.id): (r.polygon.wkb, a.labels[str(r.id)].label if str(r.id) in a.labels else "")
        for r in a.reasoning.regions
    }


def move(
    app: AppHandle, counter: MessageCounter, key: str, value: float
) -> tuple[list[SentMessage], set[str]]:
    """Move a slider as the page does (its handle's value); the messages it sent and the ids of
    the final regions it changed (added, removed, reshaped or relabelled)."""
    before = regions(app)
    counter.take()
    app.panels.parameters.param_handles[key].value = value
    assert app.state.wait_idle(30)
    sent = counter.take()
    after = regions(app)
    changed = {k for k in before.keys() | after.keys() if before.get(k) != after.get(k)}
    return sent, changed


def scene_part(sent: list[SentMessage]) -> list[SentMessage]:
    return [m for m in sent if m.node.startswith(ROOT)]


def test_a_move_that_changes_one_region_sends_that_region_only(
    app: AppHandle, counter: MessageCounter
) -> None:
    move(app, counter, TAU_P, 1.0)
    found = None
    for value in np.arange(1.1, 2.05, 0.1):
        sent, changed = move(app, counter, TAU_P, round(float(value), 2))
        if len(changed) == 1:
            found = sent, changed
            break
    assert found is not None, "no τp move between 1.1 and 2.0 changed exactly one final region"
    sent, changed = found
    scene = scene_part(sent)
    assert 1 <= len(scene) <= SCENE_PER_REGION, [(m.kind, m.node, m.props) for m in scene]
    slots = {m.node.rsplit("/", 1)[0] for m in scene}
    assert len(slots) == 1 and slots.pop().startswith(f"{ROOT}/regions/n")  # one region's nodes
    assert {m.kind for m in scene} <= {"SceneNodeUpdateMessage", "SetPositionMessage"}  # in place
    assert len(sent) - len(scene) <= GUI_MAX, [(m.kind, m.props) for m in sent]


def test_a_move_that_changes_nothing_sends_almost_nothing(app: AppHandle, counter: MessageCounter) -> None:
    move(app, counter, TAU_P, 0.5)
    sent, changed = move(app, counter, TAU_P, 0.6)
    assert not changed  # τp below the chairs' distances: the regions stay
    assert app.state.params.reasoning.tau_p == pytest.approx(0.6)
    assert scene_part(sent) == [], [(m.kind, m.node, m.props) for m in scene_part(sent)]
    assert len(sent) <= GUI_MAX


def test_every_move_stays_within_the_bound_and_removes_nothing(
    app: AppHandle, counter: MessageCounter
) -> None:
    seen_changes = 0
    for key, value in [
        (TAU_P, 3.0),
        (TAU_P, 0.0),
        ("table_rules.min_area", 1.5),
        ("table_rules.min_area", 0.3),
    ]:
        move(app, counter, key, value)  # the first visit of a value may add nodes for new ids
    for key, value in [
        (TAU_P, 3.0),
        (TAU_P, 0.0),
        ("table_rules.min_area", 1.5),
        ("table_rules.min_area", 0.3),
    ]:
        sent, changed = move(app, counter, key, value)
        seen_changes += len(changed)
        regions_sent = [m for m in sent if m.node.startswith(f"{ROOT}/regions/")]
        assert len(regions_sent) <= SCENE_PER_REGION * len(changed), (key, value, len(changed))
        assert not [m for m in sent if m.kind in ("RemoveSceneNodeMessage", "MeshMessage", "LabelMessage")]
    assert seen_changes > 10  # the moves did change regions


def shown_regions(app: AppHandle) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """(fill vertices, fill faces, label text) of every final region the scene shows."""
    scene, out, k = app.server.scene, [], 0
    while (frame := scene.get_handle_by_name(f"{ROOT}/regions/n{k}")) is not None:
        fill = scene.get_handle_by_name(f"{ROOT}/regions/n{k}/fill")
        label = scene.get_handle_by_name(f"{ROOT}/regions/n{k}/label")
        assert isinstance(fill, viser.MeshHandle) and isinstance(label, viser.LabelHandle)
        if frame.visible:
            assert label.visible
            out.append((fill.vertices, fill.faces, label.text))
        k += 1
    return out


def test_the_scene_shows_the_analysis_after_the_moves(app: AppHandle, counter: MessageCounter) -> None:
    for key, value in [
        (TAU_P, 2.0),
        ("table_rules.min_area", 1.5),
        (TAU_P, 0.4),
        ("table_rules.min_area", 0.3),
    ]:
        move(app, counter, key, value)
        a = app.state.analysis
        assert a is not None
        shown = shown_regions(app)
        assert len(shown) == len(a.reasoning.regions) > 0
        for r in a.reasoning.regions:
            v, f = polygon_triangles([r.polygon], 0.02)
            text = f"{r.id}: {a.labels[str(r.id)].label}"
            assert [s for s in shown if s[2] == text and np.allclose(s[0], v) and np.array_equal(s[1], f)]


MOVES = [
    (TAU_P, 3.0),
    (TAU_P, 0.0),
    ("table_rules.min_area", 1.5),
    ("table_rules.min_area", 0.3),
    (TAU_P, 1.4),
    ("reasoning.tau_e", 0.3),
    ("table_rules.min_area", 0.8),
    ("reasoning.tau_e", 0.1),
    (TAU_P, 1.0),
    ("table_rules.min_area", 0.3),
]


def test_every_changed_region_costs_at_most_the_bound(app: AppHandle, counter: MessageCounter) -> None:
    """Each region's nodes (``regions/n<slot>`` and below) take at most SCENE_PER_REGION messages in
    a move, and the whole scene (every layer) at most SCENE_PER_REGION per changed region: the
    issue's row (the most scene messages per changed region over the moves)."""
    assert MAX_PER_REGION == SCENE_PER_REGION
    worst, changes = 0.0, 0
    for key, value in MOVES + MOVES:  # the second round: every value seen before
        sent, changed = move(app, counter, key, value)
        changes += len(changed)
        per_slot: dict[str, int] = {}
        for m in scene_part(sent):
            parts = m.node.split("/")
            if len(parts) > 3 and parts[2] == "regions" and parts[3].startswith("n"):
                per_slot[parts[3]] = per_slot.get(parts[3], 0) + 1
        assert max(per_slot.values(), default=0) <= SCENE_PER_REGION, (key, value, per_slot)
        assert len(per_slot) <= len(changed)  # nodes of unchanged regions send nothing
        worst = max(worst, len(scene_part(sent)) / max(len(changed), 1))
    assert changes > 20
    assert worst <= SCENE_PER_REGION, worst


def test_a_label_stays_on_its_region_while_a_slider_reshapes_it(
    app: AppHandle, counter: MessageCounter
) -> None:
    """Each label is written inside its region, on its source table: τp reshapes a region, its
    label does not move (one message fewer per reshaped region)."""

    def labels() -> dict[str, tuple[float, float]]:
        a = app.state.analysis
        assert a is not None
        scene, out, k = app.server.scene, {}, 0
        by_text = {f"{r.id}: {a.labels[str(r.id)].label}": r for r in a.reasoning.regions}
        while (frame := scene.get_handle_by_name(f"{ROOT}/regions/n{k}")) is not None:
            label = scene.get_handle_by_name(f"{ROOT}/regions/n{k}/label")
            k += 1
            if not frame.visible:
                continue
            assert isinstance(label, viser.LabelHandle)
            region = by_text[label.text]
            x, y, _z = (float(v) for v in label.position)
            assert region.polygon.covers(Point(x, y)), (label.text, x, y)
            out[str(region.id)] = (x, y)
        return out

    move(app, counter, TAU_P, 0.0)
    before = labels()
    _sent, changed = move(app, counter, TAU_P, 3.0)
    after = labels()
    assert changed and len(after) == len(before)
    same = [rid for rid in before.keys() & after.keys()]
    assert same and all(np.allclose(before[rid], after[rid]) for rid in same)


def test_set_props_sends_the_changed_properties_in_one_message(app: AppHandle) -> None:
    """Several properties of one node in one message (viser's setters send one each), an unchanged
    one left out, the server's copy (what a page that connects later receives) updated."""
    scene = app.server.scene
    mesh = scene.add_mesh_simple(
        f"{ROOT}/test-set-props",
        np.zeros((3, 3), np.float32),
        np.array([[0, 1, 2]], np.uint32),
        color=(1, 2, 3),
    )
    try:
        v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
        with MessageCounter(app.server) as c:
            assert set_props(mesh, vertices=v, faces=np.array([[0, 1, 2]]), color=(9, 9, 9)) == 2
            sent = c.take()
            assert [(m.kind, m.node, m.props) for m in sent] == [
                ("SceneNodeUpdateMessage", f"{ROOT}/test-set-props", "color,vertices")
            ]
            assert set_props(mesh, vertices=v, color=(9, 9, 9)) == 0
            assert c.take() == []
            mesh.opacity = 0.5  # the handle's own setters still work
            assert [m.props for m in c.take()] == ["opacity"]
        assert np.array_equal(mesh.vertices, v) and tuple(mesh.color) == (9, 9, 9)
    finally:
        mesh.remove()


def test_what_an_analysis_changes_reaches_the_pages_in_one_batch(
    app: AppHandle, counter: MessageCounter
) -> None:
    """Every message a move's analysis sends — the scene, the metrics, the region lists and the
    panels that listen to it — is queued inside one ``server.atomic()`` block (a page applies it as
    one batch); only the slider's own value goes before it."""
    moved = 0
    for key, value in [
        (TAU_P, 0.0),
        ("table_rules.min_area", 1.5),
        (TAU_P, 3.0),
        ("table_rules.min_area", 0.3),
    ]:
        slider = app.panels.parameters.param_handles[key]._impl.uuid
        sent, changed = move(app, counter, key, value)
        if not changed:
            continue
        moved += 1
        rest = [m for m in sent if not (m.node == slider and m.props == "value")]
        gui = [m for m in rest if not m.node.startswith(ROOT)]
        assert gui and scene_part(rest)  # the metrics and the scene both changed
        assert [(m.kind, m.node, m.props) for m in rest if not m.atomic] == []
    assert moved >= 3
