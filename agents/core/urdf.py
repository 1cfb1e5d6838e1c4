"""The arm in a URDF: the chain an agent drives, cut out of the file's text before
Pinocchio reads it.

A URDF may hold more than the arm: a gripper whose joints the law should not drive,
a whole robot (a TIAGo, a Talos) of which the arm is one branch, a link and a joint
that share a name (the SO-100's "gripper"). :func:`arm_urdf` rewrites the text into
a URDF of the arm alone: the subtree below ``base``, every movable joint that is not
one of the arm's made fixed (locked at 0, its neutral position) and every continuous
joint revolute (limits -pi, pi), so that Pinocchio
merges what it carries into the arm's links and builds the model with no reduction
of its own. Pure: it reads the text it is given, and every refusal says, in dilic's
words, what is wrong and the fix.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from ..errors import ConfigError

MOVABLE = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class ArmChain:
    """The arm of a URDF: its text (the subtree of ``base``, the other joints fixed),
    its joints (depth first from the base; Pinocchio's order, which is q's, is checked
    against them where they form a tree), its base link and, when given, its tip link."""

    text: str
    joints: tuple[str, ...]
    base: str
    tip: str | None


def _parse(text: str) -> ET.Element:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as err:
        line, col = err.position
        raise ConfigError(f"arm.urdf: not valid XML (line {line}, column {col}: {str(err).split(':')[0]}); "
                          f"check the file, e.g. with check_urdf") from None
    if root.tag != "robot":
        ns, _, tag = root.tag.rpartition("}")
        tag = f"xacro:{tag}" if "xacro" in ns else tag
        raise ConfigError(f"arm.urdf: the file's root element is <{tag}>, not <robot>: give a URDF file "
                          f"(a xacro file must be expanded first: xacro arm.urdf.xacro > arm.urdf)")
    return root


def arm_urdf(text: str, joints: tuple[str, ...] | None = None, base: str | None = None,
             tip: str | None = None) -> ArmChain:
    """The URDF text of the arm in ``text``: the links below ``base`` (default: the
    file's root link), its movable joints ``joints`` (default: every movable joint
    between ``base`` and ``tip``, or below ``base`` when no tip is given), every other
    joint fixed. Raises ConfigError naming what is wrong and the fix."""
    root = _parse(text)
    links = [e.get("name") for e in root.findall("link")]
    if not links:
        raise ConfigError("arm.urdf: the URDF has no <link>")
    link_set = set(links)
    joint_elems = root.findall("joint")
    parent_of: dict[str, tuple[str, ET.Element]] = {}  # child link -> (parent link, its joint)
    children: dict[str, list[str]] = {name: [] for name in links}
    for j in joint_elems:
        name, p, c = j.get("name"), j.find("parent"), j.find("child")
        if p is None or c is None or p.get("link") not in link_set or c.get("link") not in link_set:
            raise ConfigError(f"arm.urdf: joint {name!r} does not join two links of the file (its <parent link> "
                              f"and <child link> must name links)")
        pl, cl = p.get("link"), c.get("link")
        if cl in parent_of:
            raise ConfigError(f"arm.urdf: link {cl!r} is the child of two joints; a URDF is a tree")
        parent_of[cl] = (pl, j)
        children[pl].append(cl)
    roots = [name for name in links if name not in parent_of]
    if len(roots) != 1:
        raise ConfigError(f"arm.urdf: the links form {len(roots)} trees (roots {roots}); a URDF has one root link")
    base = base if base is not None else roots[0]
    if base not in link_set:
        raise ConfigError(f"arm.base: {base!r} is no link of the URDF; its links are {links}")
    below = []  # the links of base's subtree, in the file's order
    stack = [base]
    while stack:
        name = stack.pop()
        below.append(name)
        stack.extend(reversed(children[name]))
    inside = set(below)
    path: list[ET.Element] | None = None  # the joints from base to tip
    if tip is not None:
        if tip not in link_set:
            raise ConfigError(f"arm.tip: {tip!r} is no link of the URDF; its links are {links}")
        if tip not in inside:
            raise ConfigError(f"arm.tip: link {tip!r} is not below arm.base = {base!r}; give a tip link on the arm "
                              f"that starts at the base")
        path, link = [], tip
        while link != base:
            link, j = parent_of[link]
            path.append(j)
        path.reverse()
    kept = [j for j in joint_elems if parent_of[j.find("child").get("link")][0] in inside]
    # the joints depth first from the base, as Pinocchio numbers them (the order of q)
    candidates = path if path is not None else [parent_of[name][1] for name in below[1:]]
    movable = [j.get("name") for j in candidates if j.get("type") in MOVABLE]
    for j in kept:
        if j.get("type") in ("floating", "planar") and (path is None or j in path):
            raise ConfigError(f"arm.urdf: joint {j.get('name')!r} is {j.get('type')}: the arm must be fixed to "
                              f"its base; give arm.base, the link the arm is mounted on")
    if joints is None:
        chosen = movable
    else:
        unknown = [n for n in joints if n not in movable]
        if unknown:
            where = f"between {base!r} and {tip!r}" if tip is not None else f"below {base!r}"
            raise ConfigError(f"arm.joints: {unknown} name no movable joint {where}; its movable joints are "
                              f"{movable}")
        if not joints:
            raise ConfigError(f"arm.joints is empty; name joints of the URDF: {movable}")
        chosen = list(joints)
    if not chosen:
        raise ConfigError("arm.urdf: the URDF has no movable joint" + (f" between {base!r} and {tip!r}" if tip else ""))
    drive = set(chosen)
    out = ET.Element("robot", dict(root.attrib))
    for e in root:
        if e.tag == "link" and e.get("name") in inside:
            out.append(e)
        elif e.tag == "joint" and e in kept:
            if e.get("name") not in drive and e.get("type") != "fixed":
                e = _fixed(e)
            elif e.get("type") == "continuous":
                e = _revolute(e)
            out.append(e)
        elif e.tag == "material":
            out.append(e)
    return ArmChain(text=ET.tostring(out, encoding="unicode"), joints=tuple(chosen), base=base, tip=tip)


def _fixed(joint: ET.Element) -> ET.Element:
    """A copy of ``joint`` locked at 0: type fixed, its origin kept, nothing that moves."""
    j = ET.Element("joint", {"name": joint.get("name"), "type": "fixed"})
    for tag in ("origin", "parent", "child"):
        e = joint.find(tag)
        if e is not None:
            j.append(e)
    return j


def _revolute(joint: ET.Element) -> ET.Element:
    """A continuous joint as a revolute one with limits -pi, pi (dilic's default where a
    URDF gives none): one angle per joint, as the law and the limits' check take it
    (Pinocchio keeps a continuous joint's angle as its cos and sin)."""
    j = ET.Element("joint", dict(joint.attrib, type="revolute"))
    for e in joint:
        if e.tag != "limit":
            j.append(e)
    lim = joint.find("limit")
    attrs = dict(lim.attrib) if lim is not None else {}
    attrs.update(lower=repr(-math.pi), upper=repr(math.pi))
    attrs.setdefault("effort", "0")
    attrs.setdefault("velocity", "0")
    ET.SubElement(j, "limit", attrs)
    return j
