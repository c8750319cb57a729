# presets.py: the transfer function presets the pool knows (mpi_backend/src/transfer/transfer_function.cpp),
# described as in docs/transfer_functions.md, for GET /presets and the render pre-check.
from __future__ import annotations

from app.models import PresetInfo

PRESETS: tuple[PresetInfo, ...] = (
    PresetInfo(name="ct-bone", tuned_for="cthead",
               description="opaque ivory bone surface, shaded; the ramp starts above the soft-tissue tail"),
    PresetInfo(name="ct-skin", tuned_for="cthead", description="opaque shaded skin surface (also shows the head rest)"),
    PresetInfo(name="ct-soft-tissue", tuned_for="cthead",
               description="see-through reddish soft tissue with a faint skull, unshaded"),
    PresetInfo(name="mr-brain", tuned_for="mrbrain", description="grey see-through brain, scalp fat faded out"),
    PresetInfo(name="engine", tuned_for="engine", description="blue-grey engine block with opaque steel inserts, shaded"),
    PresetInfo(name="aneurism-vessels", tuned_for="aneurism", description="red shaded vessels with the aneurysm"),
    PresetInfo(name="linear-grey", tuned_for="any", description="X-ray-like grey ramp, fits every data set"),
)
PRESET_NAMES = tuple(p.name for p in PRESETS)


def preset_for(dataset: str) -> str:
    """The preset tuned for a data set, else linear-grey (the viewer's default choice)."""
    for p in PRESETS:
        if p.tuned_for == dataset:
            return p.name
    return "linear-grey"


def unknown_preset_message(name: str) -> str:
    return f'unknown transfer function preset "{name}" (valid presets: {", ".join(PRESET_NAMES)})'
