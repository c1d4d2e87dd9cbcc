# SPDX-License-Identifier: GPL-3.0-or-later
"""The one error type of the Blender layer.

Everything that refuses the user's data for a reason the user can act on (a missing bone,
a NaN key, an action that cannot be edited) raises a subclass of `TwistError` with the
message to show, and leaves the data as it was. Operators report it, the batch records it;
no layer converts one kind into another.
"""

from __future__ import annotations


class TwistError(ValueError):
    """The data cannot be refined as asked; nothing was changed. The message is for the user."""
