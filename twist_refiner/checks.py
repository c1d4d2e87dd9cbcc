# SPDX-License-Identifier: GPL-3.0-or-later
"""Can this run here? Every check behind a poll, a greyed-out button or a refused call.

One function per question, returning why not (a message for the user) or None, so a
button's tooltip, the panel's hint and the error of a scripted call say the same thing.
`poll(cls, problem)` is how every operator's poll uses them.
"""

from __future__ import annotations

import bpy

from . import anim_io, original, rig, rig_chains

SELECT_ARMATURE = "Select an armature"


def poll(cls: type, problem: str | None) -> bool:
    """An operator's poll: True if there is no problem, else tell Blender why not."""
    if problem is not None:
        cls.poll_message_set(problem)
    return problem is None


def is_armature(obj: bpy.types.Object | None) -> bool:
    return obj is not None and obj.type == "ARMATURE"


def active_armature(context: bpy.types.Context) -> bpy.types.Object | None:
    """The active object if it is an armature."""
    obj = context.active_object
    return obj if is_armature(obj) else None


def object_problem(obj: bpy.types.Object | None) -> str | None:
    """Why `obj`'s assigned action cannot be refined in place, or None if it can."""
    if obj is None:
        return "No active object"
    if not is_armature(obj):
        return f'"{obj.name}" is not an armature'
    action = anim_io.assigned_action(obj)[0]
    if action is None:
        return f'"{obj.name}" has no animation data or no action assigned'
    if original.refined_of(action) is not None:
        return f'"{obj.name}" plays the original take for comparison: press Compare to go back to the refined one'
    return anim_io.edit_problem(obj)


def run_problem(context: bpy.types.Context) -> str | None:
    """Why Detect / Refine Twist cannot run on the active object, in words for the panel."""
    obj = active_armature(context)
    if obj is None:
        return SELECT_ARMATURE
    problem = object_problem(obj)
    if problem:
        return problem
    chains = rig_chains.chains_for_object(obj)
    if not chains:
        return "No joint chains: add or detect them under Chains"
    return rig.shared_rest_problem(obj, anim_io.sharing_objects(obj), list(chains))


def chain_edit_problem(context: bpy.types.Context, *, needs_chains: bool = False) -> str | None:
    """Why the active armature's chain list cannot be edited (or, `needs_chains`, shortened)."""
    obj = active_armature(context)
    if obj is None:
        return SELECT_ARMATURE
    if obj.data.library is not None or obj.data.override_library is not None:
        return f'Armature "{obj.data.name}" is linked; its chains cannot be edited here'
    if needs_chains and not len(obj.data.twist_refiner_chains.chains):
        return "No stored chain to remove"
    return None


def results_problem(context: bpy.types.Context) -> str | None:
    """Why there are no stored results to review on the active armature's action (the refined
    one while its original is played for comparison)."""
    obj = active_armature(context)
    if obj is None:
        return SELECT_ARMATURE
    action = original.results_action(obj)
    if action is None:
        return f'"{obj.name}" has no action'
    if not len(action.twist_refiner_results.intervals):
        return "No results: run Detect first"
    return None


def original_problem(context: bpy.types.Context) -> str | None:
    """Why there is no kept original take to compare with or restore on the active armature."""
    obj = active_armature(context)
    action = anim_io.assigned_action(obj)[0] if obj is not None else None
    if action is None or (original.original_of(action) is None and original.refined_of(action) is None):
        return "No original take is kept: it is kept by the first Refine Twist that changes keys"
    return None
