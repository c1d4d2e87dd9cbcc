# SPDX-License-Identifier: GPL-3.0-or-later
"""The one place that knows how actions differ between Blender versions.

4.2/4.3 keep F-curves on `action.fcurves`; 4.4/4.5 store them in the channelbag of the
assigned slot (with `action.fcurves` as a legacy view of the first slot); 5.0 has
channelbags only. Everything else in the add-on goes through these functions so that
no other module branches on `bpy.app.version` for actions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy

_SLOTTED = bpy.app.version >= (4, 4, 0)
_CHANNELBAG_ONLY = bpy.app.version >= (5, 0, 0)


@dataclass
class ActionChannels:
    """The F-curves of one action as seen by one animated object (its assigned slot).

    `fcurves` is None when the slot has no channelbag yet (an action with no curves).
    """

    action: bpy.types.Action
    slot: object | None
    fcurves: object | None
    groups: object | None = None
    _index: dict[tuple[str, int], bpy.types.FCurve] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        # One pass instead of `fcurves.find`, which scans every curve on each call.
        if self.fcurves is not None:
            self._index = {(fc.data_path, fc.array_index): fc for fc in self.fcurves}

    def find(self, data_path: str, index: int = 0) -> bpy.types.FCurve | None:
        """The F-curve for `data_path[index]`, or None."""
        return self._index.get((data_path, index))

    def new(self, data_path: str, index: int, group: str = "") -> bpy.types.FCurve:
        """Create an F-curve in this slot's channelbag, in action group `group` if given."""
        if self.fcurves is None:
            raise RuntimeError(f'Action "{self.action.name}" has no F-curves for this object to add to')
        if _CHANNELBAG_ONLY:
            fc = self.fcurves.new(data_path, index=index, group_name=group)
        elif _SLOTTED:
            fc = self.fcurves.new(data_path, index=index)
            # 4.4/4.5 channelbags take no group argument: assign the group afterwards.
            if group and self.groups is not None:
                fc.group = self.groups.get(group) or self.groups.new(group)
        else:
            fc = self.fcurves.new(data_path, index=index, action_group=group)
        self._index[(data_path, index)] = fc
        return fc

    def remove(self, fcurve: bpy.types.FCurve) -> None:
        """Remove an F-curve created by `new` (used to undo a failed write)."""
        self._index.pop((fcurve.data_path, fcurve.array_index), None)
        self.fcurves.remove(fcurve)


def _channelbag(action: bpy.types.Action, slot) -> object | None:
    """The channelbag of `slot` in `action` (4.4+), or None."""
    if _CHANNELBAG_ONLY:
        from bpy_extras import anim_utils

        return anim_utils.action_get_channelbag_for_slot(action, slot)
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                return bag
    return None


def assigned_action(obj: bpy.types.Object) -> tuple[bpy.types.Action | None, object | None]:
    """The action (and on 4.4+ the slot) assigned in the object's animation data."""
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return None, None
    return anim.action, (anim.action_slot if _SLOTTED else None)


def sharing_objects(obj: bpy.types.Object) -> list[bpy.types.Object]:
    """The other objects animated by the same F-curves: the same action (and on 4.4+ the same slot)."""
    action, slot = assigned_action(obj)
    if action is None:
        return []
    return [o for o in bpy.data.objects if o != obj and assigned_action(o) == (action, slot)]


def channels_for(obj: bpy.types.Object) -> ActionChannels | None:
    """The F-curves the object's assigned action holds for it, or None without an action."""
    action, slot = assigned_action(obj)
    if action is None:
        return None
    return _channels(action, slot)


def channels_in(obj: bpy.types.Object, action: bpy.types.Action) -> ActionChannels:
    """The F-curves another action (a copy of the assigned one) holds for the slot the object
    plays, found by the slot's identifier."""
    _assigned, slot = assigned_action(obj)
    if _SLOTTED and slot is not None:
        slot = next((s for s in action.slots if s.identifier == slot.identifier), None)
    return _channels(action, slot)


def _channels(action: bpy.types.Action, slot) -> ActionChannels:
    if not _SLOTTED:
        return ActionChannels(action, None, action.fcurves, action.groups)
    if slot is None:
        # 4.4/4.5 keep a legacy view of the first slot; 5.0 has nothing without a slot.
        if _CHANNELBAG_ONLY:
            return ActionChannels(action, None, None)
        return ActionChannels(action, None, action.fcurves, action.groups)
    bag = _channelbag(action, slot)
    if bag is not None:
        return ActionChannels(action, slot, bag.fcurves, bag.groups)
    if not _CHANNELBAG_ONLY and len(action.slots) and action.slots[0] == slot:
        return ActionChannels(action, slot, action.fcurves, action.groups)
    return ActionChannels(action, slot, None)


def assign_action(obj: bpy.types.Object, action: bpy.types.Action) -> None:
    """Make `action` the object's action, on the slot named as the one it played (4.4+)."""
    anim = obj.animation_data_create()
    identifier = anim.action_slot.identifier if _SLOTTED and anim.action_slot is not None else None
    anim.action = action
    if _SLOTTED and anim.action_slot is None and len(action.slots):
        anim.action_slot = next((s for s in action.slots if s.identifier == identifier), action.slots[0])


def edit_problem(obj: bpy.types.Object) -> str | None:
    """Why the object's assigned action cannot be edited in place, or None if it can."""
    action, _slot = assigned_action(obj)
    if action is None:
        return f'"{obj.name}" has no action assigned'
    if obj.animation_data.use_tweak_mode:
        return f'"{obj.name}" is in NLA tweak mode; exit tweak mode to refine its action'
    if action.library is not None:
        return f'Action "{action.name}" is linked from library "{action.library.filepath}" and cannot be edited'
    if action.override_library is not None:
        return f'Action "{action.name}" is a library override; its keys cannot be edited here'
    if not action.is_editable:
        return f'Action "{action.name}" is not editable'
    return None
