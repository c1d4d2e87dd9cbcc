# SPDX-License-Identifier: GPL-3.0-or-later
"""Joint chains: which parent-child-grandchild bones the refiner works on.

`detect_chains` finds the limb chains of a humanoid rig without Blender. Names are
matched as normalized tokens rather than a list of literal bone names: a namespace
(`mixamorig12:`) and known prefixes (`DEF-`, `CC_Base_`, `Bip01 `) are stripped, the side
token is taken out (`Left`, `.L`, `_r`, `L_`, Daz `lShldr`), and what remains is mapped to
a role (shoulder, upper_arm, forearm, hand, finger, thigh, shin, foot, toe). Where the
names say nothing, mirrored limbs are found in the hierarchy instead. A limb segment split
into in-line bones (Daz's lShldrBend > lShldrTwist) starts its chains at the bone named as its
twist bone, read with the bones above it (`Chain.above`); where the names do not say which
in-line bone rolls (Rigify's DEF- halves, MakeHuman's upperarm01/02), those chains are left out
and a warning says so.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Container, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import NamedTuple

import numpy as np

from .text import plural

FORMS = ("direct", "hinge")
"""`direct`: the child hangs from the parent. `hinge`: the child is the nearest bone below
a hinge (elbow, knee) that can take the counter-twist; the hinge bones are carried along."""


@dataclass(frozen=True)
class Chain:
    """A twist chain: the parent's twist is checked against the child's.

    grandchild is only needed by the `paper` estimator; None means "use the child's
    own bone axis", and a child with several children uses its Z axis whatever is named
    (`rest.grandchild_direction`). middle: the bones between parent and child, root-first, for a chain
    across a hinge (upper arm > forearm > hand): they do not twist about the chain axis,
    are carried along and are never changed; the child takes the counter-twist. above: the bones
    of the parent's own limb segment above it, root-first, where the segment is split into in-line
    bones (Daz's lShldrBend above lShldrTwist): the parent's rotation is read together with theirs,
    as the whole segment's, and only the parent is changed.
    """

    parent: str
    child: str
    grandchild: str | None = None
    middle: tuple[str, ...] = ()
    above: tuple[str, ...] = ()

    @property
    def form(self) -> str:
        """'hinge' for a chain across middle bones, else 'direct'."""
        return "hinge" if self.middle else "direct"

    @property
    def bones(self) -> tuple[str, ...]:
        """Parent, middle bones and child, root-first."""
        return (self.parent, *self.middle, self.child)

    @property
    def reads(self) -> tuple[str, ...]:
        """Every bone whose rotation the chain reads: the above bones, then `bones`."""
        return (*self.above, *self.bones)

    @property
    def label(self) -> str:
        """'RightArm > RightForeArm > RightHand': how the UI and reports name the chain."""
        return " > ".join(self.bones)


ParentOf = Callable[[str], "str | None"]
"""A rig's parent links: the name of a bone's parent, None at a root."""


def bones_between(parent_of: ParentOf, parent: str, child: str) -> tuple[str, ...] | None:
    """The bones strictly between `parent` and `child`, root-first as `Chain.middle` lists them;
    None when `child` is not below `parent`."""
    names = []
    bone = parent_of(child)
    while bone is not None and bone != parent:
        names.append(bone)
        bone = parent_of(bone)
    return tuple(reversed(names)) if bone is not None else None


def segment_above(parent_of: ParentOf, bone: str) -> tuple[str, ...]:
    """The bones above a named twist bone in its split limb segment, root-first, from the segment's
    named bone down (lShldrBend above lShldrTwist); () for any other bone. Detection gives its
    chains this `Chain.above`, and a chain stored by its bone names gets it back here."""
    if not parse_name(bone).helper:
        return ()
    names = []
    up = parent_of(bone)
    while up is not None:
        parsed = parse_name(up)
        names.append(up)
        if parsed.role is not None:
            return tuple(reversed(names))
        if not parsed.helper:
            return ()
        up = parent_of(up)
    return ()


def chain_problem(names: Container[str], parent_of: ParentOf, chain: Chain, rig: str = "the armature") -> str | None:
    """Why `chain` cannot be refined on a rig with these bones and links, or None when it can;
    every entry point checks a chain here, so a chain is judged alike in Blender and without it.
    `rig` names the rig in the message."""
    if not chain.parent or not chain.child:
        return "Chain needs a parent and a child bone"
    missing = [n for n in (chain.parent, chain.child, chain.grandchild) if n and n not in names]
    if missing:
        return f"{rig} has no bone named " + ", ".join(f'"{n}"' for n in missing)
    if chain.parent == chain.child:
        return f'"{chain.parent}" is both parent and child'
    inside = bones_between(parent_of, chain.parent, chain.child)
    if inside is None:
        return f'"{chain.child}" is not below "{chain.parent}" in the hierarchy'
    if chain.middle and inside != chain.middle:
        return "its middle bones are not the bones between parent and child"
    if chain.above and (
        any(n not in names for n in chain.above)
        or bones_between(parent_of, chain.above[0], chain.parent) != chain.above[1:]
    ):
        return f'its bones above "{chain.parent}" are not the bones just above it in the hierarchy'
    return None


def skip_note(chain: Chain, reason: str) -> str:
    """The warning for a chain left out of a run, in the same words on every path."""
    return f"Skipped chain {chain.label}: {reason}"


def without_rotating_between(
    chains: list[Chain], parent_of: ParentOf, rotates: Callable[[str], bool], warn: Callable[[str], None]
) -> list[Chain]:
    """The chains whose child can be held: across the bones between it and the parent only while
    they keep their rest pose, so a direct chain over a rotating twist bone is left out and said
    so; a chain across a hinge carries its middle bones along, rotating or not."""
    kept = []
    for chain in chains:
        inside = () if chain.middle else bones_between(parent_of, chain.parent, chain.child) or ()
        moving = [name for name in inside if rotates(name)]
        if moving:
            warn(skip_note(chain, ", ".join(f'"{n}"' for n in moving) + " between them rotates"))
        else:
            kept.append(chain)
    return kept


ALL_SPAN_ROTATING = (
    "Every chain spans a rotating bone between parent and child; pick direct children in the Twist panel"
)
"""Why a run has no chain left after `without_rotating_between`."""


@dataclass(frozen=True)
class ChainDetection:
    """What detection found and how, with a sentence the UI can show as is.

    method: 'names', 'hierarchy' or 'none'.
    """

    chains: list[Chain] = field(default_factory=list)
    method: str = "none"
    message: str = ""
    hinges: list[Chain] = field(default_factory=list)
    """Chains across the elbow and knee (upper arm > forearm > hand, thigh > shin > foot)
    the rig allows; whether the data make them hinges is the engine's call
    (`engine.hinge_problem`). `with_hinges` puts them in processing order."""
    warnings: list[str] = field(default_factory=list)
    """Sentences about what looks wrong, such as a limb found on one side only."""

    def with_hinges(self) -> list[Chain]:
        """The chains with each hinge chain after the chain of the same parent, root-first."""
        return with_hinges(self.chains, self.hinges)

    def __iter__(self):
        return iter(self.chains)

    def __len__(self) -> int:
        return len(self.chains)

    def __getitem__(self, i: int) -> Chain:
        return self.chains[i]


def with_hinges(chains: list[Chain], hinges: list[Chain]) -> list[Chain]:
    """`chains` with each hinge chain placed after the chain that has its parent (else at the end).

    Processing order matters: a direct chain corrects an error whose counter-twist is in
    the bone below the parent before the hinge chain looks across that bone.
    """
    out = list(chains)
    for hinge in hinges:
        at = max((k + 1 for k, c in enumerate(out) if c.parent == hinge.parent), default=len(out))
        out.insert(at, hinge)
    return out


BoneRecord = tuple[str, "str | None", Sequence[float]]
"""(name, parent name or None, head position in armature space)."""

SIDES = ("L", "R")

ARM_ROLES = ("shoulder", "upper_arm", "forearm", "hand", "finger")
LEG_ROLES = ("thigh", "shin", "foot", "toe")

_ARM_TARGETS = ("shoulder", "upper_arm", "forearm")
"""Arm roles whose twist is refined; legs refine thigh and shin (the paper's targets)."""
_LEG_TARGETS = ("thigh", "shin")

_ROLE_WORDS = {
    "shoulder": {"shoulder", "clavicle", "clav", "collar"},
    "upper_arm": {"arm", "upperarm", "uparm", "shldr", "shldrbend", "humerus"},
    "forearm": {"forearm", "lowerarm", "loarm", "forearmbend"},
    "hand": {"hand", "wrist"},
    "thigh": {"upleg", "upperleg", "thigh", "thighbend", "femur"},
    "shin": {"leg", "lowerleg", "loleg", "shin", "calf"},
    "foot": {"foot"},
    "toe": {"toe", "toes", "toebase", "ball"},
}
_WORD_ROLE = {word: role for role, words in _ROLE_WORDS.items() for word in words}

_FINGER_RANK = {"middle": 0, "mid": 0, "index": 1, "ring": 2, "pinky": 3, "pinkie": 3, "little": 3}
"""Among the hand's nearest finger bones, the preferred grandchild: a middle finger lines up best."""
_FINGER_WORDS = set(_FINGER_RANK) | {"thumb", "finger", "fingers", "carpal", "metacarpal", "palm"}

_HELPER_WORDS = {"twist", "roll", "share", "twst"}
"""Tokens of twist helper bones, which are never chain bones."""

_PREFIX_RE = re.compile(r"^(?:(?P<rigify>def|org)[-_.]|cc_base_|bip0*\d+[ _])", re.IGNORECASE)
_REJECT_PREFIX_RE = re.compile(r"^(?:mch|vis|wgt)[-_.]", re.IGNORECASE)
_TOKEN_RE = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")
_SIDE_WORDS = {"l": "L", "left": "L", "r": "R", "right": "R"}

_CLOSE = 0.02
"""Relative tolerance for "this point lies on that segment" in the hierarchy fallback."""
_MIRROR = 0.05
"""Tolerance, as a fraction of the rig's height, for two limbs being mirror images."""
_MIN_LIMB = 0.15
"""A limb's two long bones together must span this fraction of the rig's height."""


@dataclass(frozen=True)
class BoneName:
    """What a bone name says: its family (namespace and Rigify layer), side and role."""

    family: tuple[str, str]
    side: str | None
    role: str | None
    finger_rank: int = 4
    helper: bool = False


def parse_name(name: str) -> BoneName:
    """Split a bone name into family, side and role tokens."""
    namespace, _, rest = name.rpartition(":")
    rest = rest.rpartition("|")[2]
    rigify = ""
    if _REJECT_PREFIX_RE.match(rest):
        return BoneName((namespace.lower(), "mch"), None, None)
    match = _PREFIX_RE.match(rest)
    if match:
        rigify = (match.group("rigify") or "").upper()
        rest = rest[match.end() :]
    tokens = _TOKEN_RE.findall(rest)
    sides = {_SIDE_WORDS[t.lower()] for t in tokens if t.lower() in _SIDE_WORDS}
    words = [t.lower() for t in tokens if t.lower() not in _SIDE_WORDS and not t.isdigit()]
    family = (namespace.lower(), rigify)
    side = sides.pop() if len(sides) == 1 else None
    if _HELPER_WORDS.intersection(words):
        return BoneName(family, side, None, helper=True)
    role = _WORD_ROLE.get("".join(words))
    finger_rank = 4
    if role is None and _FINGER_WORDS.intersection(words):
        role = "finger"
        finger_rank = min((_FINGER_RANK.get(w, 4) for w in words), default=4)
        finger_rank = 5 if "thumb" in words else finger_rank
    return BoneName(family, side, role, finger_rank)


class _Skeleton:
    """Parent links, depths and heads of the input bones, by index."""

    def __init__(self, bones: Sequence[BoneRecord]) -> None:
        self.names = [str(b[0]) for b in bones]
        self.index = {n: i for i, n in enumerate(self.names)}
        self.parent = [self.index.get(b[1]) if b[1] is not None else None for b in bones]
        self.heads = np.array([np.asarray(b[2], dtype=float) for b in bones]).reshape(-1, 3)
        self.children: list[list[int]] = [[] for _ in self.names]
        for i, p in enumerate(self.parent):
            if p is not None:
                self.children[p].append(i)
        self.depth = [self._depth(i) for i in range(len(self.names))]
        self.subtree = self._subtree_sizes()
        self.extent = np.ptp(self.heads, axis=0) if len(self.names) else np.zeros(3)
        self.size = float(np.linalg.norm(self.extent))

    def _depth(self, i: int) -> int:
        depth = 0
        seen = {i}
        while self.parent[i] is not None and self.parent[i] not in seen:
            i = self.parent[i]
            seen.add(i)
            depth += 1
        return depth

    def _subtree_sizes(self) -> list[int]:
        """Bones at and below each bone, deepest first: no recursion, so any depth of hierarchy works."""
        sizes = [1] * len(self.names)
        for i in sorted(range(len(self.names)), key=lambda k: -self.depth[k]):
            p = self.parent[i]
            if p is not None and self.depth[p] < self.depth[i]:
                sizes[p] += sizes[i]
        return sizes

    def is_descendant(self, i: int, ancestor: int) -> bool:
        """True when `ancestor` is above `i` in the hierarchy."""
        seen = set()
        while self.parent[i] is not None and i not in seen:
            seen.add(i)
            i = self.parent[i]
            if i == ancestor:
                return True
        return False

    def between(self, ancestor: int, i: int) -> tuple[str, ...]:
        """Names of the bones strictly between `ancestor` and its descendant `i`, root-first."""
        names = []
        i = self.parent[i]
        while i is not None and i != ancestor:
            names.append(self.names[i])
            i = self.parent[i]
        return tuple(names[::-1])

    def chain(self, parent: int, child: int, grand: int | None, hinge: bool = False, above: list[int] = ()) -> Chain:
        """The Chain of these bone indices; a hinge chain carries the bones between parent and child."""
        return Chain(
            self.names[parent],
            self.names[child],
            self.names[grand] if grand is not None else None,
            self.between(parent, child) if hinge else (),
            tuple(self.names[a] for a in above),
        )

    def distinct(self, a: int, b: int) -> bool:
        """The two heads are apart, so the twist axis between them is defined."""
        return float(np.linalg.norm(self.heads[b] - self.heads[a])) > 1e-4 * max(self.size, 1e-9)


class _LimbChain(NamedTuple):
    """A found chain with the side and the role of its parent, for the mirror check."""

    chain: Chain
    side: str
    role: str
    left_out: bool = False
    """The parent is one of a split segment's in-line bones and the names do not say it holds the roll."""


_HINGES = (("upper_arm", "forearm", "hand"), ("thigh", "shin", "foot"))
"""Parent, hinge and child roles of the chains across the elbow and the knee."""


def _segments(skel: _Skeleton, picked: dict[str, int], limb_roles: tuple[str, ...]) -> dict[str, list[int]]:
    """Each picked role's bones, root-first: the picked bone and, where a limb segment is split into
    in-line bones (Daz's lShldrBend > lShldrTwist, Rigify's DEF-upper_arm.L > DEF-upper_arm.L.001),
    the bones down to the next role's bone, when each is a half of the same role or named a twist bone."""
    roles = [r for r in limb_roles if r in picked]
    out = {role: [picked[role]] for role in roles}
    for role, below in pairwise(roles):
        if not skel.is_descendant(picked[below], picked[role]):
            continue
        inside = skel.between(picked[role], picked[below])
        parsed = [parse_name(name) for name in inside]
        if inside and all(p.helper or p.role == role for p in parsed):
            out[role] += [skel.index[name] for name in inside]
    return out


def _roll_bone(skel: _Skeleton, segment: list[int]) -> int | None:
    """The bone that holds a limb segment's roll, so the chains below the segment start there: the
    segment's bone when it is one bone, its named twist bone when it is split (Daz's lShldrTwist);
    None when the names do not say which of the in-line bones rolls (Rigify's DEF-upper_arm.L and
    .001, MakeHuman's upperarm01.L and 02.L, where both may carry part of it)."""
    if len(segment) == 1:
        return segment[0]
    twist = [b for b in segment if parse_name(skel.names[b]).helper]
    return twist[-1] if twist else None


def _chains_from_roles(
    skel: _Skeleton, roles: dict[tuple[str, str], list[int]], ranks: dict[int, int]
) -> list[_LimbChain]:
    """Resolve each role's bone per side, root-first, and link roles that descend from each other."""
    chains: list[_LimbChain] = []
    for side in SIDES:
        for limb_roles, targets in ((ARM_ROLES, _ARM_TARGETS), (LEG_ROLES, _LEG_TARGETS)):
            picked: dict[str, int] = {}
            above: int | None = None
            for role in limb_roles:
                candidates = roles.get((role, side), [])
                if above is not None:
                    below = [c for c in candidates if skel.is_descendant(c, above)]
                    candidates = below or ([] if role == "finger" else candidates)
                if not candidates:
                    continue
                best = min(candidates, key=lambda c: (skel.depth[c], ranks.get(c, 0), skel.names[c]))
                picked[role] = best
                above = best
            if "hand" in picked and "finger" not in picked:
                kids = skel.children[picked["hand"]]
                if kids:
                    picked["finger"] = max(kids, key=lambda c: skel.subtree[c])
            segments = _segments(skel, picked, limb_roles)
            chains += _direct_chains(skel, picked, segments, limb_roles, targets, side)
            chains += _hinge_chains(skel, picked, segments, limb_roles, side)
    return chains


def _direct_chains(
    skel: _Skeleton,
    picked: dict[str, int],
    segments: dict[str, list[int]],
    limb_roles: tuple[str, ...],
    targets: tuple[str, ...],
    side: str,
) -> list[_LimbChain]:
    """Each target role's chain to the next role's bone, from the bone that holds the segment's roll."""
    out = []
    for k, role in enumerate(limb_roles[:-1]):
        if role not in targets or role not in picked:
            continue
        child = picked.get(limb_roles[k + 1])
        if child is None or not skel.is_descendant(child, picked[role]):
            continue
        roll = _roll_bone(skel, segments[role])
        parent = segments[role][-1] if roll is None else roll
        if not skel.distinct(parent, child):
            continue
        grand = picked.get(limb_roles[k + 2]) if k + 2 < len(limb_roles) else None
        if grand is not None and not skel.is_descendant(grand, child):
            grand = None
        above = segments[role][: segments[role].index(parent)]
        out.append(_LimbChain(skel.chain(parent, child, grand, above=above), side, role, roll is None))
    return out


def _hinge_chains(
    skel: _Skeleton, picked: dict[str, int], segments: dict[str, list[int]], limb_roles: tuple[str, ...], side: str
) -> list[_LimbChain]:
    """The chains across the limb's hinge, where the rig has parent, hinge and child in line: to the
    bone below the hinge and, where the hinge's segment has a named twist bone (Daz's lForearmTwist),
    to that bone too; the clip decides which one runs (`chain_forms.choose_forms`)."""
    out = []
    for upper, hinge, lower in _HINGES:
        if not {upper, hinge, lower} <= picked.keys() or upper not in limb_roles:
            continue
        if not (skel.is_descendant(picked[hinge], picked[upper]) and skel.is_descendant(picked[lower], picked[hinge])):
            continue
        parent = _roll_bone(skel, segments[upper])
        if parent is None or not skel.distinct(parent, picked[hinge]):
            continue
        after = limb_roles.index(lower) + 1
        grand = picked.get(limb_roles[after]) if after < len(limb_roles) else None
        if grand is not None and not skel.is_descendant(grand, picked[lower]):
            grand = None
        above = segments[upper][: segments[upper].index(parent)]
        out.append(_LimbChain(skel.chain(parent, picked[lower], grand, True, above), side, f"{upper} hinge"))
        twist = _roll_bone(skel, segments[hinge])
        if twist is not None and twist != picked[hinge]:
            chain = skel.chain(parent, twist, picked[lower], True, above)
            out.append(_LimbChain(chain, side, f"{upper} hinge to {hinge} twist"))
    return out


def _detect_by_names(skel: _Skeleton) -> list[_LimbChain]:
    """The chains of the name family (namespace, Rigify layer) that explains the most chains."""
    families: dict[tuple[str, str], dict[tuple[str, str], list[int]]] = {}
    ranks: dict[int, int] = {}
    for i, name in enumerate(skel.names):
        parsed = parse_name(name)
        if parsed.role is None or parsed.side is None:
            continue
        families.setdefault(parsed.family, {}).setdefault((parsed.role, parsed.side), []).append(i)
        if parsed.role == "finger":
            ranks[i] = parsed.finger_rank
    preference = {"": 0, "DEF": 1, "ORG": 2}
    best: list[_LimbChain] = []
    best_key: tuple[int, int] | None = None
    for family, roles in families.items():
        chains = _chains_from_roles(skel, roles, ranks)
        key = (-sum(1 for c in chains if not c.chain.middle), preference.get(family[1], 3))
        if chains and (best_key is None or key < best_key):
            best, best_key = chains, key
    return best


def _is_helper(skel: _Skeleton, i: int) -> bool:
    """A twist helper: named so, or a leaf whose head lies inside the parent's segment."""
    if parse_name(skel.names[i]).helper:
        return True
    p = skel.parent[i]
    if p is None or skel.children[i]:
        return False
    for s in skel.children[p]:
        if s == i or not skel.children[s]:
            continue
        seg = skel.heads[s] - skel.heads[p]
        length = float(np.linalg.norm(seg))
        if length <= 1e-9:
            continue
        rel = skel.heads[i] - skel.heads[p]
        t = float(rel @ seg) / length**2
        off = float(np.linalg.norm(rel - t * seg))
        if _CLOSE < t < 1.0 - _CLOSE and off < _CLOSE * length:
            return True
    return False


def _kept_children(skel: _Skeleton, keep: list[bool]) -> list[list[int]]:
    """Children after removing helpers, a removed bone's children going to its parent."""
    out: list[list[int]] = [[] for _ in skel.names]
    for i in range(len(skel.names)):
        if not keep[i]:
            continue
        p = skel.parent[i]
        while p is not None and not keep[p]:
            p = skel.parent[p]
        if p is not None:
            out[p].append(i)
    return out


def _limb_paths(skel: _Skeleton, kids: list[list[int]]) -> list[list[int]]:
    """Unbranched runs of 3+ bones that start at a child of a branching bone."""
    paths = []
    for b in range(len(skel.names)):
        if len(kids[b]) < 2:
            continue
        for start in kids[b]:
            path = [start]
            while len(kids[path[-1]]) == 1:
                path.append(kids[path[-1]][0])
            if len(path) >= 3:
                paths.append(path)
    return paths


def _detect_by_hierarchy(skel: _Skeleton) -> list[_LimbChain]:
    """Mirrored limbs off the spine, arms above the root and legs below.

    Blender's armature space has Z up and the character's left at +X, but a rig imported
    without applying its transform may stand along Y or face X. So each axis is tried as
    the one the limbs mirror across, with the longer of the other two as the height (Z
    counts upward; another axis points toward most of the bones, the upper body): the
    reading that finds the most chains wins, X across and Z up on a tie.
    """
    keep = [not _is_helper(skel, i) for i in range(len(skel.names))]
    kids = _kept_children(skel, keep)
    roots = [i for i in range(len(skel.names)) if skel.parent[i] is None]
    if not roots:
        return []
    root = max(roots, key=lambda r: skel.subtree[r])
    paths = _limb_paths(skel, kids)
    best: list[_LimbChain] = []
    for lateral in (0, 1, 2):
        up = max((a for a in (2, 1, 0) if a != lateral), key=lambda a: skel.extent[a])
        upward = 1.0 if up == 2 else (1.0 if np.mean(skel.heads[:, up]) >= skel.heads[root, up] else -1.0)
        chains = _mirrored_limbs(skel, kids, paths, root, lateral, up, upward)
        if len(chains) > len(best):
            best = chains
    return best


def _mirrored_limbs(
    skel: _Skeleton, kids: list[list[int]], paths: list[list[int]], root: int, lateral: int, up: int, upward: float
) -> list[_LimbChain]:
    """The limb chains among `paths` when the limbs mirror across axis `lateral` and `up` * `upward` points up."""
    height = float(skel.extent[up])
    if height <= 0.0:
        return []
    tol = _MIRROR * height
    mirror = np.ones(3)
    mirror[lateral] = -1.0
    limbs = []
    for path in paths:
        heads = skel.heads[path]
        seg = np.linalg.norm(np.diff(heads, axis=0), axis=1)
        pair = seg[:-1] + seg[1:]
        upper = int(np.argmax(pair))
        if pair[upper] < _MIN_LIMB * height or abs(heads[-1, lateral]) < tol:
            continue
        limbs.append((path, upper))
    found: list[tuple[tuple[int, int, str], list[_LimbChain]]] = []
    for path, upper in limbs:
        end = skel.heads[path[-1]]
        mirrored = [p for p, _ in limbs if p is not path and np.all(np.abs(skel.heads[p[-1]] * mirror - end) < tol)]
        if not mirrored:
            continue
        side = 0 if end[lateral] > 0 else 1
        is_arm = upward * (float(np.mean(skel.heads[path, up])) - skel.heads[root, up]) > 0.0
        first = upper - 1 if is_arm and upper >= 1 else upper
        limb, side_name = ("arm" if is_arm else "leg"), SIDES[side]
        limb_chains = []
        for k in range(first, min(upper + 2, len(path) - 1)):
            parent, child = path[k], path[k + 1]
            if k + 2 < len(path):
                grand: int | None = path[k + 2]
            else:
                grand = max(kids[child], key=lambda c: skel.subtree[c]) if kids[child] else None
            if skel.distinct(parent, child):
                limb_chains.append(_LimbChain(skel.chain(parent, child, grand), side_name, f"{limb} {k - upper}"))
            if k == upper and k + 2 < len(path) and skel.distinct(parent, child):
                grand = path[k + 3] if k + 3 < len(path) else None
                hinge = skel.chain(parent, path[k + 2], grand, hinge=True)
                limb_chains.append(_LimbChain(hinge, side_name, f"{limb} hinge"))
        found.append(((side, 0 if is_arm else 1, skel.names[path[0]]), limb_chains))
    return [chain for _key, limb_chains in sorted(found, key=lambda f: f[0]) for chain in limb_chains]


def _mirror_warnings(found: list[_LimbChain]) -> list[str]:
    """A sentence for each chain whose mirror image on the other side was not found."""
    roles = {side: {f.role for f in found if f.side == side} for side in SIDES}
    other = {"L": "R", "R": "L"}
    words = {"L": "left", "R": "right"}
    lonely = [f for f in found if f.role not in roles[other[f.side]]]
    return [
        f"Chain {f.chain.label} was found on the {words[f.side]} side but its mirror on the "
        f"{words[other[f.side]]} side was not: check the {words[other[f.side]]} limb's bone names "
        "or add the chain by hand."
        for f in lonely
    ]


def _left_out_warning(found: list[_LimbChain]) -> list[str]:
    """One sentence naming the chains left out because a split segment's names do not say which bone rolls."""
    labels = [f.chain.label for f in found if f.left_out]
    if not labels:
        return []
    return [
        f"Left out {plural(len(labels), 'chain')} ({', '.join(labels)}): each parent is one of the in-line bones a "
        "limb segment is split into, and their names do not say which one holds its roll, so a correction could go "
        "to the wrong bone; add the chain by hand where you know."
    ]


def _detection(found: list[_LimbChain], method: str, message: str) -> ChainDetection:
    chains = [f.chain for f in found if not f.chain.middle and not f.left_out]
    warnings = _mirror_warnings(found) + _left_out_warning(found)
    return ChainDetection(
        chains,
        method,
        " ".join([message.format(n=len(chains)), *warnings]),
        [f.chain for f in found if f.chain.middle and not f.left_out],
        warnings,
    )


def detect_chains(bones: Sequence[BoneRecord]) -> ChainDetection:
    """The limb chains of a rig, root-first per limb so corrections cascade down it."""
    if not bones:
        return ChainDetection([], "none", "The armature has no bones.")
    skel = _Skeleton(bones)
    found = _detect_by_names(skel)
    if found:
        return _detection(found, "names", "Found {n} chains from the bone names.")
    found = _detect_by_hierarchy(skel)
    if found:
        return _detection(
            found, "hierarchy", "Found {n} chains from the bone hierarchy (the names are not a known rig's)."
        )
    return ChainDetection(
        [],
        "none",
        "No limb chains found: the bone names match no known rig naming (CMU, Mixamo, Rigify, "
        "Unreal, Character Creator, Daz, Biped, .L/.R) and the hierarchy has no mirrored limbs "
        "of 3 or more bones. Add chains by hand.",
    )
