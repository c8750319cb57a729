# test_transfer_function.py: the server's check of inline transfer functions (docs/transfer_functions.md).
from __future__ import annotations

import pytest

from app.transfer_function import TransferFunctionError, check_inline_tf

DOC_EXAMPLE = {
    "name": "my-bone", "domain": "normalized",
    "opacity": [[0.40, 0.0], [0.50, 0.6], {"value": 0.62, "alpha": 1.0}],
    "color": [[0.40, 0.8, 0.7, 0.55], [0.62, 1.0, 0.97, 0.88], [0.9, 1.0]],
    "shading": {"enabled": True, "ambient": 0.2, "diffuse": 0.7, "specular": 0.3, "shininess": 20,
                "lights": [{"direction": [-0.36, 0.48, 0.8], "intensity": 1}]},
}


def test_the_documented_example_passes():
    assert check_inline_tf(DOC_EXAMPLE) is DOC_EXAMPLE
    assert check_inline_tf({}) == {}
    assert check_inline_tf({"domain": "absolute", "opacity": [[1000, 0], [2000, 1]]})
    assert check_inline_tf({"opacity": [[0.3, 0], [0.3, 1]]})  # equal values make a step


@pytest.mark.parametrize("tf,words", [
    ({"opacity": [[0.5, 2.0]]}, "opacity[0].alpha must be in [0, 1]"),
    ({"opacity": [[0.4, 0], [0.3, 1]]}, "opacity[1].value must be >= opacity[0].value"),
    ({"opacity": [[1.5, 0]]}, "normalized"),
    ({"opacity": [[float("nan"), 0]]}, "finite"),
    ({"opacity": [[0.5]]}, "[value, alpha]"),
    ({"opacity": [{"value": 0.5}]}, "opacity[0].alpha is required"),
    ({"color": [[0.5, 1, 2, 0]]}, "color[0].g"),
    ({"color": [{"value": 0.5, "grey": 1, "rgb": [1, 1, 1]}]}, "exactly one"),
    ({"opactiy": []}, 'unknown key "opactiy"'),
    ({"domain": "log"}, "domain"),
    ({"shading": {"lights": [{"direction": [0, 0, 0]}]}}, "must not be zero"),
    ({"shading": {"lights": [{"direction": [0, 0, 1]}] * 9}}, "at most 8"),
    ({"shading": {"ambient": -1}}, "shading.ambient must be >= 0"),
    ({"shading": {"glow": 1}}, 'unknown key "glow" in shading'),
    ({"opacity": [[0, 0]] * 1025}, "at most 1024"),
])
def test_errors_name_the_point(tf, words):
    with pytest.raises(TransferFunctionError) as e:
        check_inline_tf(tf)
    assert words in str(e.value)
