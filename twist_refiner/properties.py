# SPDX-License-Identifier: GPL-3.0-or-later
"""Data the add-on stores in the .blend: tool settings, chain sets, refine results.

- `Scene.twist_refiner` (TwistRefinerSettings): threshold, estimator, frame range.
- `Armature.twist_refiner_chains` (TwistChainSet): the chains for that rig.
- `Action.twist_refiner_results` (TwistResults): the flagged intervals of the last run,
  kept with the action so the review survives save and reload.
"""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from .core import engine, outcome

ESTIMATOR_ITEMS = [
    ("KINEMATIC", "Kinematic", "Child twist from the whole child rotation, with level-shift checks (recommended)"),
    ("PAPER", "Paper", "The published azimuth estimator, for comparison and reproduction"),
]

FRAME_RANGE_ITEMS = [
    ("ACTION", "Whole Action", "Every keyed frame of the action"),
    ("SCENE", "Scene Range", "The scene's start to end frame"),
    ("PREVIEW", "Preview Range", "The scene's preview range (falls back to the scene range when off)"),
]

INTERVAL_STATE_ITEMS = [
    ("PENDING", "Pending", "Not reviewed yet: corrected by Refine Twist unless other intervals were reviewed"),
    ("ACCEPTED", "Accepted", "Will be corrected by Refine Twist"),
    ("IGNORED", "Ignored", "Will be left as it is"),
]

STATUS_ITEMS = [(key.upper(), label, label) for key, label in outcome.STATUS_LABELS.items()]
"""What became of an interval (core.outcome's statuses, upper-case as Blender's enums are)."""

REVIEW_SETTINGS = ("jump_sets_preview", "show_shading", "show_plot")
"""Scene settings of the review, not of a run (the runs' redo panel does not show them)."""

DEFAULT_EASE = 3
"""Frames a partial Strength fades in and out over, until the animator sets another."""

THRESHOLD_DESCRIPTION = (
    "Smallest counter-rotation speed between parent and child that is flagged, in degrees "
    "per second, so it means the same at any frame rate: 120°/s is 1° between frames at "
    "120 fps and 4° at 30 fps"
)


def threshold_property(name: str = "Threshold (°/s)", **options):
    """The threshold as the scene settings, the operators and the preferences offer it."""
    return FloatProperty(
        name=name,
        description=THRESHOLD_DESCRIPTION,
        default=engine.DEFAULT_THRESHOLD,
        min=1.0,
        soft_max=1000.0,
        precision=0,
        **options,
    )


def estimator_property(name: str = "Estimator", **options):
    """The estimator choice as the scene settings, the operators and the preferences offer it."""
    return EnumProperty(
        name=name,
        description="How the child's counter-twist is estimated: Kinematic (recommended) or the published method",
        items=ESTIMATOR_ITEMS,
        default="KINEMATIC",
        **options,
    )


def frame_range_property(**options):
    """The frames a run reads and may change, as the scene settings and the operators offer it."""
    return EnumProperty(
        name="Frame Range",
        description="The frames that are searched and corrected; keys outside stay as they are",
        items=FRAME_RANGE_ITEMS,
        default="ACTION",
        **options,
    )


def max_interval_property(**options):
    """The longest correctable interval, as the scene settings and the operators offer it."""
    return FloatProperty(
        name="Longest Interval",
        description=(
            "A twist offset that does not return within this time is flagged but not corrected; "
            "it is converted to frames at the scene's frame rate"
        ),
        default=engine.DEFAULT_MAX_INTERVAL,
        min=0.05,
        soft_max=30.0,
        unit="TIME_ABSOLUTE",
        **options,
    )


def markers_property(**options):
    """Timeline markers on or off, as the scene settings and the operators offer it."""
    return BoolProperty(
        name="Timeline Markers",
        description="Add a timeline marker at the start of each flagged interval (removed again by Clear)",
        default=False,
        **options,
    )


def redraw_editors(_owner, context: bpy.types.Context) -> None:
    """Update callback: the shading and the plot follow the settings and the selected interval at once."""
    from . import overlay

    overlay.tag_redraw(context)


def min_confidence_property(**options):
    """The lowest confidence corrected, as the scene settings and the operators offer it."""
    return FloatProperty(
        name="Minimum Confidence",
        description="Intervals with a lower confidence are flagged but not corrected (0 corrects all)",
        default=engine.DEFAULT_MIN_CONFIDENCE,
        min=0.0,
        max=1.0,
        subtype="FACTOR",
        **options,
    )


def estimator_key(enum_value: str) -> str:
    """The engine's estimator name for a UI enum value."""
    return enum_value.lower()


class TwistRefinerSettings(bpy.types.PropertyGroup):
    """Per-scene tool settings shown in the panel and used as operator defaults."""

    threshold: threshold_property()
    estimator: estimator_property()
    frame_range: frame_range_property()
    max_interval: max_interval_property()
    min_confidence: min_confidence_property()
    use_markers: markers_property()
    show_shading: BoolProperty(
        name="Shade Intervals",
        description="Shade the flagged frame ranges in the Graph Editor and Dope Sheet, coloured by status",
        default=True,
        update=redraw_editors,
    )
    show_plot: BoolProperty(
        name="Twist Plot",
        description=(
            "Draw the twist of the selected interval's parent and child about the chain axis, before and after, "
            "in the Graph Editor"
        ),
        default=True,
        update=redraw_editors,
    )
    jump_sets_preview: BoolProperty(
        name="Set Preview Range",
        description="Go to Interval also sets the preview range to the interval with a margin, to play it in a loop",
        default=False,
    )


CHAIN_FORM_ITEMS = [
    (
        "DIRECT",
        "Direct",
        "The child takes the counter-twist; bones between parent and child must keep their rest pose",
    ),
    (
        "HINGE",
        "Across a Hinge",
        "The bones between parent and child are a hinge (elbow, knee) that does not twist: they are carried "
        "along unchanged and the child below them takes the counter-twist",
    ),
]
"""TwistChain.form: the core's chain forms (core.chains.FORMS) as the chain list offers them."""


class TwistChain(bpy.types.PropertyGroup):
    """One chain of a rig: parent twist checked against its child."""

    enabled: BoolProperty(name="Enabled", description="Check and refine this chain; off leaves it alone", default=True)
    parent: StringProperty(name="Parent", description="Bone whose twist is corrected")
    child: StringProperty(name="Child", description="Bone that keeps its global orientation")
    grandchild: StringProperty(name="Grandchild", description="Bone after the child (used by the Paper estimator)")
    form: EnumProperty(
        name="Form",
        description="How the child hangs from the parent",
        items=CHAIN_FORM_ITEMS,
        default="DIRECT",
    )


class TwistChainSet(bpy.types.PropertyGroup):
    """The chains stored with an armature; empty and not initialized means automatic."""

    chains: CollectionProperty(type=TwistChain, name="Chains", description="The chains refined, in order")
    active_index: IntProperty(name="Active Chain", description="The chain shown for editing below the list", default=0)
    initialized: BoolProperty(
        name="Initialized",
        description="The chain list was filled (automatically or by hand) and is used as is",
        default=False,
    )


class TwistInterval(bpy.types.PropertyGroup):
    """One flagged interval of the last detect or refine run."""

    bone: StringProperty(name="Bone", description="Parent bone of the chain")
    child: StringProperty(name="Child", description="Child bone of the chain")
    form: EnumProperty(
        name="Form",
        description="The form of the chain the interval was found on (across a hinge: read through the bones between)",
        items=CHAIN_FORM_ITEMS,
        default="DIRECT",
    )
    frame_start: IntProperty(name="First Frame", description="First frame with the twist offset (scene frame)")
    frame_end: IntProperty(name="Last Frame", description="Last frame with the twist offset (scene frame)")
    peak: FloatProperty(name="Peak Offset", description="Largest twist offset in the interval, degrees")
    confidence: FloatProperty(
        name="Confidence",
        description="How clean the counter-rotation evidence is, from 0 (doubtful) to 1 (certain)",
        min=0.0,
        max=1.0,
        subtype="FACTOR",
    )
    state: EnumProperty(
        name="Review",
        description="The animator's decision on this interval",
        items=INTERVAL_STATE_ITEMS,
        default="PENDING",
        update=redraw_editors,
    )
    applied: BoolProperty(name="Corrected", description="This interval was corrected in the action")
    strength: FloatProperty(
        name="Strength",
        description=(
            "Share of the offset Refine Twist removes: 1 corrects fully, less keeps part of it (eased in and out at "
            "the interval's edges), 0 keeps it all"
        ),
        default=1.0,
        min=0.0,
        max=1.0,
        subtype="FACTOR",
        update=redraw_editors,
    )
    ease: IntProperty(
        name="Ease (frames)",
        description="Frames over which a partial Strength fades in and out at the interval's edges, so it adds no jump",
        default=DEFAULT_EASE,
        min=0,
        soft_max=30,
        update=redraw_editors,
    )
    status: EnumProperty(
        name="Status",
        description="What the interval is and what was done with it",
        items=STATUS_ITEMS,
        default="TO_CORRECT",
    )
    reason: StringProperty(name="Reason", description="Why the interval has its status, in words")


class TwistResults(bpy.types.PropertyGroup):
    """Results of the last run on this action."""

    intervals: CollectionProperty(
        type=TwistInterval, name="Intervals", description="The flagged intervals of the last run"
    )
    active_index: IntProperty(
        name="Active Interval",
        description="The interval selected in the list",
        default=-1,
        update=redraw_editors,
    )
    summary: StringProperty(name="Summary", description="What the last run did")
    estimator: StringProperty(name="Estimator", description="The estimator of the last run")
    threshold: FloatProperty(name="Threshold (°/s)", description="The threshold of the last run, degrees per second")
    detect_only: BoolProperty(name="Detect Only", description="The last run only flagged, changing nothing")
    warnings: StringProperty(name="Warnings", description="What the last run warned about, one warning a line")
    original: PointerProperty(
        type=bpy.types.Action,
        name="Original",
        description="The take from before the first Refine Twist, kept for comparison and to go back",
    )
    refined: PointerProperty(
        type=bpy.types.Action,
        name="Refined",
        description="On a kept original: the refined action it belongs to",
    )
    keys_fingerprint: StringProperty(
        name="Keys Fingerprint",
        description="Digest of the chain bones' rotation keys as the last Refine Twist wrote them",
    )
    advice: StringProperty(
        name="Advice", description="What to change when flagged intervals could not be corrected (frame rate, range)"
    )


_classes = (TwistRefinerSettings, TwistChain, TwistChainSet, TwistInterval, TwistResults)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


def register() -> None:
    _register_classes()
    bpy.types.Scene.twist_refiner = PointerProperty(
        type=TwistRefinerSettings, name="Twist Refiner", description="Twist Refiner settings of this scene"
    )
    bpy.types.Armature.twist_refiner_chains = PointerProperty(
        type=TwistChainSet, name="Twist Chains", description="The chains Twist Refiner checks on this rig"
    )
    bpy.types.Action.twist_refiner_results = PointerProperty(
        type=TwistResults, name="Twist Results", description="Twist Refiner's results for this action"
    )


def unregister() -> None:
    del bpy.types.Action.twist_refiner_results
    del bpy.types.Armature.twist_refiner_chains
    del bpy.types.Scene.twist_refiner
    _unregister_classes()
