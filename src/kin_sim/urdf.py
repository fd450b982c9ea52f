"""URDF for a planar arm: revolute joints about z, one capsule-like box link per segment, and
a massless `end_effector` link fixed at the tip whose frame is the measured end effector."""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from kin_sim.arm import Arm

EE_LINK = "end_effector"


def _link(name: str, length: float, radius: float, mass: float) -> str:
    # Geometry centred half-way along +x so the link frame sits at the joint (URDF convention).
    inertia = mass * (length**2) / 12.0 + 1e-6
    geom = f'<geometry><box size="{length:.9g} {2 * radius:.9g} {2 * radius:.9g}"/></geometry>'
    origin = f'<origin xyz="{length / 2:.9g} 0 0" rpy="0 0 0"/>'
    return (
        f"  <link name={quoteattr(name)}>\n"
        f"    <inertial>{origin}<mass value=\"{mass:.9g}\"/>"
        f"<inertia ixx=\"1e-6\" ixy=\"0\" ixz=\"0\" iyy=\"{inertia:.9g}\" iyz=\"0\" izz=\"{inertia:.9g}\"/></inertial>\n"
        f"    <visual>{origin}{geom}</visual>\n"
        f"    <collision>{origin}{geom}</collision>\n"
        f"  </link>\n"
    )


def _massless(name: str) -> str:
    # A tiny explicit inertial keeps Bullet from inventing mass=1 (and warning about it).
    return (f"  <link name={quoteattr(name)}><inertial><mass value=\"1e-6\"/>"
            "<inertia ixx=\"1e-9\" ixy=\"0\" ixz=\"0\" iyy=\"1e-9\" iyz=\"0\" izz=\"1e-9\"/></inertial></link>\n")


def arm_urdf(arm: Arm, link_density: float = 2.0) -> str:
    """URDF text for `arm`. Link masses scale with length (kg per metre = link_density)."""
    parts = [f'<?xml version="1.0"?>\n<robot name={quoteattr(arm.name)}>\n', _massless(arm.base_frame)]
    parent, offset = arm.base_frame, 0.0
    for i, (length, name) in enumerate(zip(arm.links, arm.joint_names, strict=True)):
        child = f"link{i}"
        lo, hi = arm.limits[i]
        parts.append(_link(child, float(length), arm.link_radius, link_density * float(length)))
        parts.append(
            f"  <joint name={quoteattr(name)} type=\"revolute\">\n"
            f"    <parent link={quoteattr(parent)}/><child link={quoteattr(child)}/>\n"
            f"    <origin xyz=\"{offset:.9g} 0 0\" rpy=\"0 0 0\"/><axis xyz=\"0 0 1\"/>\n"
            f"    <limit lower=\"{lo:.12g}\" upper=\"{hi:.12g}\" effort=\"50\" velocity=\"6\"/>\n"
            f"  </joint>\n"
        )
        parent, offset = child, float(length)
    parts.append(_massless(EE_LINK))
    parts.append(
        f"  <joint name=\"{EE_LINK}_joint\" type=\"fixed\">\n"
        f"    <parent link={quoteattr(parent)}/><child link=\"{EE_LINK}\"/>\n"
        f"    <origin xyz=\"{offset:.9g} 0 0\" rpy=\"0 0 0\"/>\n"
        f"  </joint>\n"
    )
    parts.append("</robot>\n")
    return "".join(parts)
