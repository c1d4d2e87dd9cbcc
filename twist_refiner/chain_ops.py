# SPDX-License-Identifier: GPL-3.0-or-later
"""Editing an armature's chain set: add, remove, reset to automatic detection.

The first edit stores the automatic chains, each limb in the form the action supports (across
the hinge or direct, as a run would take it), so the user edits what a run would use.
"""

from __future__ import annotations

import bpy

from . import checks, refine, rig_chains
from .core.chain_forms import FormChoice
from .core.chains import ChainDetection


def reset_chains(context: bpy.types.Context) -> tuple[ChainDetection, FormChoice]:
    """Store the active armature's automatic chains in the forms its action supports."""
    obj = context.active_object
    found, choice = refine.automatic_chains(obj, context.scene)
    rig_chains.fill(obj.data, choice.chains)
    return found, choice


def ensure_stored(context: bpy.types.Context) -> None:
    """Before the first edit: store the automatic chains, so editing starts from what a run would use."""
    if rig_chains.is_automatic(context.active_object.data):
        reset_chains(context)


class _EditsChains:
    """Shared by the chain operators: one undo step each, and only where the chain list can be edited."""

    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return checks.poll(cls, checks.chain_edit_problem(context))


class ANIM_OT_twist_chain_add(_EditsChains, bpy.types.Operator):
    """Add a chain, starting from the active bone, its child and grandchild"""

    bl_idname = "anim.twist_chain_add"
    bl_label = "Add Chain"

    def execute(self, context: bpy.types.Context) -> set[str]:
        armature = context.active_object.data
        ensure_stored(context)
        chain_set = armature.twist_refiner_chains
        item = chain_set.chains.add()
        bone = armature.bones.active
        if bone is not None:
            item.parent = bone.name
            if bone.children:
                item.child = bone.children[0].name
                if bone.children[0].children:
                    item.grandchild = bone.children[0].children[0].name
        chain_set.active_index = len(chain_set.chains) - 1
        return {"FINISHED"}


class ANIM_OT_twist_chain_remove(_EditsChains, bpy.types.Operator):
    """Remove the active chain from the list"""

    bl_idname = "anim.twist_chain_remove"
    bl_label = "Remove Chain"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return checks.poll(cls, checks.chain_edit_problem(context, needs_chains=True))

    def execute(self, context: bpy.types.Context) -> set[str]:
        chain_set = context.active_object.data.twist_refiner_chains
        index = chain_set.active_index
        if not 0 <= index < len(chain_set.chains):
            self.report({"ERROR"}, "No active chain to remove")
            return {"CANCELLED"}
        chain_set.chains.remove(index)
        chain_set.active_index = min(index, len(chain_set.chains) - 1)
        return {"FINISHED"}


class ANIM_OT_twist_chains_edit(_EditsChains, bpy.types.Operator):
    """Keep the automatically found chains with the armature, to switch them on or off, change, add or remove them"""

    bl_idname = "anim.twist_chains_edit"
    bl_label = "Edit Chains"

    def execute(self, context: bpy.types.Context) -> set[str]:
        armature = context.active_object.data
        ensure_stored(context)
        self.report({"INFO"}, f"{len(armature.twist_refiner_chains.chains)} chains stored for editing")
        return {"FINISHED"}


class ANIM_OT_twist_chains_reset(_EditsChains, bpy.types.Operator):
    """Throw away the edited chain list and use the chains found from bone names and hierarchy again"""

    bl_idname = "anim.twist_chains_reset"
    bl_label = "Reset Chains to Automatic"

    def execute(self, context: bpy.types.Context) -> set[str]:
        found, choice = reset_chains(context)
        self.report({"INFO"} if found.chains else {"WARNING"}, " ".join([found.message, *choice.notes]))
        return {"FINISHED"}


_classes = (ANIM_OT_twist_chain_add, ANIM_OT_twist_chain_remove, ANIM_OT_twist_chains_edit, ANIM_OT_twist_chains_reset)
register, unregister = bpy.utils.register_classes_factory(_classes)
