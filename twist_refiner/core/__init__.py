# SPDX-License-Identifier: GPL-3.0-or-later
"""The pure core of Twist Refiner: numpy only, no Blender.

Rotations, swing-twist decomposition, twist-error detection and correction, chain
detection from bone names, BVH reading and writing, synthetic errors and metrics.
"""
