# test_stream_merge.py: a WebSocket update merged into the client's state (app/stream.py merged_state). The drag's
# shortcut (only the view moves: the view copied in, nothing validated again) must give exactly the request the
# general merge (the state dumped, the update merged in, the whole validated) gives, for any state and any drag.
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from app.models import RenderRequest, StreamUpdate
from app.stream import _merge_all, _with_view, merged_state

ANGLE = st.floats(-720, 720, allow_nan=False)
ROTATIONS = st.sampled_from([None, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                             [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]])
INLINE_TF = {"opacity": [[0.0, 0.0], [0.4, 0.0], [0.6, 0.8], [1.0, 1.0]], "color": [[0.0, 1, 1, 1], [1.0, 1, 0.8, 0.6]]}


@st.composite
def views(draw, fields=("azimuth", "elevation", "roll", "zoom", "rotation")):
    """A view dict that sets any subset of the view's fields (a drag sends azimuth and elevation)."""
    out = {}
    for name in draw(st.lists(st.sampled_from(fields), unique=True)):
        out[name] = (draw(ROTATIONS) if name == "rotation" else draw(st.floats(0.1, 8)) if name == "zoom"
                     else draw(ANGLE))
    return out


@st.composite
def states(draw):
    body = {"dataset": draw(st.sampled_from(["cthead", "engine"])), "view": draw(views()),
            "width": draw(st.integers(1, 1024)), "transfer_function": draw(st.sampled_from(["ct-bone", INLINE_TF])),
            "quality": {"ert": draw(st.floats(0.5, 1.0))}, "format": draw(st.sampled_from(["png", "jpeg"]))}
    return RenderRequest.model_validate(body)


def other_fields(draw, state: RenderRequest) -> dict:
    """Render fields besides the view, as the viewer and the load test send them with every update: each
    either the state's own value (nothing changes) or another one."""
    mine = state.model_dump(mode="json")
    choices = {"dataset": ["cthead", "engine"], "width": [16, 256, 1024], "height": [64, 512],
               "transfer_function": ["ct-bone", "engine", INLINE_TF], "method": ["auto", "1d", "2d"],
               "format": ["png", "jpeg"], "quality": [{"ert": 0.95}, {"ert": mine["quality"]["ert"]}, mine["quality"]],
               "compositing": ["automatic"], "crop": [None], "grid": [None], "background": [[0.0, 0.0, 0.0], None]}
    out = {}
    for name in draw(st.lists(st.sampled_from(sorted(choices)), unique=True)):
        same = draw(st.booleans())
        out[name] = mine[name] if same and name in mine else draw(st.sampled_from(choices[name]))
    return out


@settings(max_examples=400, deadline=None)
@given(data=st.data(), state=states(), view=views(), moving=st.booleans(), seq=st.none() | st.integers(0, 10**6))
def test_a_drag_merges_as_the_general_merge_does(data, state, view, moving, seq):
    message = {"type": "view", "moving": moving, "view": view}
    message.update(other_fields(data.draw, state))
    if seq is not None:
        message["client_seq"] = seq
    update = StreamUpdate.model_validate(message)
    full = _merge_all(state, update)
    assert merged_state(state, update).model_dump() == full.model_dump()
    unchanged = all(message[k] == state.model_dump(mode="json")[k] for k in message
                    if k not in ("type", "moving", "client_seq", "view"))
    if unchanged:  # the shortcut's own result, checked apart (merged_state took it)
        quick = _with_view(state, update.view)
        assert quick.model_dump() == full.model_dump() and quick.to_wire("x") == full.to_wire("x")
        for name, value in view.items():  # and the update's fields did land
            got = getattr(quick.view, name)
            assert got == value or (isinstance(value, float) and math.isclose(got, value))


def test_other_updates_take_the_general_merge():
    state = RenderRequest.model_validate({"dataset": "cthead", "view": {"azimuth": 10}})
    both = merged_state(state, StreamUpdate.model_validate({"type": "view", "view": {"elevation": 5}, "width": 80}))
    assert (both.width, both.view.azimuth, both.view.elevation) == (80, 10, 5)
    moved = merged_state(state, StreamUpdate.model_validate({"type": "view", "dataset": "engine"}))
    assert moved.transfer_function == "engine"  # a new data set brings its preset
    with pytest.raises(ValidationError) as e:  # "view": null is no view: the general merge says so
        merged_state(state, StreamUpdate.model_validate({"type": "view", "view": None}))
    assert e.value.errors()[0]["loc"][0] == "view"


def test_the_viewers_drag_message_takes_the_shortcut(monkeypatch):
    """web/viewer.js and scripts/loadtest.py send every render field with each update: while only the view
    moves, the general merge (and its validation of the whole request) is not run."""
    import app.stream as stream

    state = RenderRequest.model_validate({"dataset": "cthead", "transfer_function": "ct-bone", "width": 256,
                                          "height": 256, "method": "auto", "compositing": "automatic"})
    message = {"type": "view", "moving": True, "client_seq": 7, "dataset": "cthead", "transfer_function": "ct-bone",
               "method": "auto", "compositing": "automatic", "view": {"azimuth": 33, "elevation": 15},
               "width": 256, "height": 256, "format": "png"}

    def refuse(*_):
        raise AssertionError("the general merge ran for a drag")

    monkeypatch.setattr(stream, "_merge_all", refuse)
    got = merged_state(state, StreamUpdate.model_validate(message))
    assert (got.view.azimuth, got.view.elevation, got.width) == (33, 15, 256)
    with pytest.raises(AssertionError, match="general merge"):  # a changed field is the general merge's
        merged_state(state, StreamUpdate.model_validate({**message, "width": 128}))
