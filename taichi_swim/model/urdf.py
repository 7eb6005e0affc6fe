"""URDF -> :class:`~taichi_swim.model.spec.ModelSpec`.

Parsing goes through yourdfpy; a light lxml pass in front of it checks what yourdfpy does not (well-formed XML,
required attributes, joint types, link references, tree structure, geometry sizes, mesh files) so that every
problem raises :class:`URDFError` naming the offending joint or link.

Mass properties come from the collision geometry only (``<inertial>`` is ignored): each geom is a solid of
uniform ``density`` (kg/m^3), times ``mass_scale``. Supported geometry: ``box``, ``sphere``, ``cylinder`` and
``capsule`` (axis = the geom's z; ``length`` is the cylindrical part, the caps add ``radius`` at each end) and
``mesh`` (loaded with trimesh relative to the URDF's directory, and only from inside it unless the caller allows
another ``mesh_root``; a mesh that does not enclose a volume is replaced by its convex hull). A link without collision geometry is massless.

Fixed joints are folded into the parent body. The ``floating`` argument chooses the base, except that a root link
named ``world`` is always welded (ROOT_FIXED), and a geometry-less root attached to its single child by a
``floating`` joint (or, for ``world``, a ``fixed`` one) is dropped: that child becomes the root, floating or fixed,
at the joint's origin (``root_pos``/``root_rot``).
"""
from __future__ import annotations

import heapq
import io
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
import yourdfpy
from lxml import etree

from .spec import (GEOM_BOX, GEOM_CAPSULE, GEOM_CYLINDER, GEOM_MESH, GEOM_SPHERE, PRISMATIC, REVOLUTE,
                         ROOT_FIXED, ROOT_FREE, ModelSpec)

HUMANOID_URDF = Path(__file__).resolve().parent.parent / "assets" / "humanoid_box.urdf"  #: the packaged 23-DoF humanoid

_MOVABLE = {"revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC}
_ROOT_ONLY = {"floating"}  # allowed only between a geometry-less root ("world") and its single child
_UNSUPPORTED = {"planar"}


class URDFError(ValueError):
    """A URDF that cannot be turned into a ModelSpec; the message names the offending joint or link."""


MAX_URDF_BYTES = 16 * 2**20     #: larger URDF documents are refused
MAX_MESH_BYTES = 64 * 2**20     #: larger mesh files are refused
MAX_LINKS = 1000                #: URDFs with more links are refused
TINY_MASS_RATIO = 1e-6          #: a body lighter than this times its parent's mass gets a warning


# ----------------------------------------------------------------------------------------------------------------
# geometry and mass properties


@dataclass
class _Geom:
    """One collision geom at unit density: box frame, volume and mass properties, all in its link's frame."""

    link: str
    type: int
    pose: np.ndarray      # (4, 4) box frame (centre + axes) of geom_half
    half: np.ndarray      # (3,) half extents, m
    volume: float         # m^3
    com: np.ndarray       # (3,) centre of volume, m
    inertia: np.ndarray   # (3, 3) about com per unit density, m^5

    def moved(self, T: np.ndarray) -> "_Geom":
        """The same geom expressed in a frame where its link frame has pose ``T`` (4, 4)."""
        R = T[:3, :3]
        return _Geom(self.link, self.type, T @ self.pose, self.half, self.volume, R @ self.com + T[:3, 3],
                     R @ self.inertia @ R.T)


def box_inertia(mass: float, size) -> np.ndarray:
    """(3, 3) inertia about the centre of a solid box of full extents ``size`` (3,) m and ``mass`` kg."""
    a, b, c = np.asarray(size, dtype=np.float64) ** 2
    return mass / 12.0 * np.diag([b + c, a + c, a + b])


def _primitive(kind: str, dims: dict[str, float]) -> tuple[int, np.ndarray, float, np.ndarray]:
    """(type, half extents, volume, inertia per unit density about the centre) of a primitive, axis z."""
    if kind == "box":
        size = np.asarray(dims["size"])
        vol = float(np.prod(size))
        return GEOM_BOX, size / 2, vol, box_inertia(vol, size)
    r = dims["radius"]
    if kind == "sphere":
        vol = 4.0 / 3.0 * np.pi * r ** 3
        return GEOM_SPHERE, np.full(3, r), vol, np.eye(3) * 0.4 * vol * r * r
    h = dims["length"]
    vc = np.pi * r * r * h
    if kind == "cylinder":
        ixx = vc * (3 * r * r + h * h) / 12
        return GEOM_CYLINDER, np.array([r, r, h / 2]), vc, np.diag([ixx, ixx, vc * r * r / 2])
    vs = 4.0 / 3.0 * np.pi * r ** 3  # two hemispherical caps, centres of the caps' flat faces at z = +-h/2
    ixx = vc * (h * h / 12 + r * r / 4) + vs * (0.4 * r * r + h * h / 4 + 3 * h * r / 8)
    izz = vc * r * r / 2 + vs * 0.4 * r * r
    return GEOM_CAPSULE, np.array([r, r, h / 2 + r]), vc + vs, np.diag([ixx, ixx, izz])


def _mesh_geom(link: str, path: Path, scale, origin: np.ndarray) -> _Geom:
    """A mesh geom: trimesh volume/inertia (convex hull when not a closed volume), oriented bounding box."""
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise URDFError(f"link '{link}': cannot load mesh '{path}': {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise URDFError(f"link '{link}': mesh '{path}' has no triangles")
    if not np.isfinite(mesh.vertices).all():
        raise URDFError(f"link '{link}': mesh '{path}' has NaN or infinite vertices")
    try:
        return _mesh_properties(link, path, mesh, scale, origin)
    except URDFError:
        raise
    except Exception as exc:  # qhull (degenerate, flat or collinear points) and trimesh raise their own types
        raise URDFError(f"link '{link}': mesh '{path}' is degenerate (no solid convex hull): "
                        f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}") from None


def _mesh_properties(link: str, path: Path, mesh, scale, origin: np.ndarray) -> _Geom:
    if scale is not None:
        mesh.apply_scale(scale)
    if not mesh.is_volume:
        mesh = mesh.convex_hull
    if not mesh.volume > 0:
        raise URDFError(f"link '{link}': mesh '{path}' encloses no volume")
    obb = mesh.bounding_box_oriented.primitive
    box = np.array(obb.transform, dtype=np.float64)
    if np.linalg.det(box[:3, :3]) < 0:
        box[:3, 2] *= -1
    local = _Geom(link, GEOM_MESH, box, np.asarray(obb.extents, dtype=np.float64) / 2, float(mesh.volume),
                  np.asarray(mesh.center_mass, dtype=np.float64),
                  np.asarray(mesh.moment_inertia, dtype=np.float64) / mesh.density)
    return local.moved(origin)


def _combine(geoms: list[_Geom], density: float) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass kg, com (3,), inertia about com (3, 3)) of several geoms in one frame (parallel-axis theorem)."""
    if not geoms:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    masses = np.array([density * g.volume for g in geoms])
    mass = float(masses.sum())
    com = sum(m * g.com for m, g in zip(masses, geoms)) / mass
    inertia = np.zeros((3, 3))
    for m, g in zip(masses, geoms):
        d = g.com - com
        inertia += density * g.inertia + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, com, 0.5 * (inertia + inertia.T)


# ----------------------------------------------------------------------------------------------------------------
# validation pass (lxml)


def _numbers(elem, attr: str, n: int, where: str, default: str | None = None) -> np.ndarray:
    """Parse ``n`` floats from ``elem``'s attribute ``attr``; ``where`` names the element in error messages."""
    text = elem.get(attr, default) if elem is not None else default
    if text is None:
        raise URDFError(f"{where}: missing required attribute '{attr}'")
    try:
        values = np.array([float(x) for x in text.replace(",", " ").split()], dtype=np.float64)
    except ValueError:
        raise URDFError(f"{where}: attribute {attr}='{text}' is not a list of numbers") from None
    if values.size != n or not np.all(np.isfinite(values)):
        raise URDFError(f"{where}: attribute {attr}='{text}' must be {n} finite number(s)")
    return values


def _resolve_mesh(filename: str, base_dir: Path, mesh_root: Path | None = None) -> Path:
    """Mesh path: relative to the URDF directory, ``file://`` or absolute, or ``package://pkg/rest`` (rest is looked
    for under the URDF directory and its parent). The file must lie inside the URDF's directory, or inside
    ``mesh_root`` when the caller gives one: paths that leave it (``..``, absolute, ``file://``, symbolic links)
    are refused."""
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    candidates = [base_dir / filename]
    if filename.startswith("package://"):
        rest = filename[len("package://"):].partition("/")[2]
        candidates = [base_dir / rest, base_dir.parent / rest]
    root = (mesh_root if mesh_root is not None else base_dir).resolve()
    inside = [c for c in candidates if c.resolve().is_relative_to(root)]
    if not inside:
        raise URDFError(f"mesh file '{filename}' lies outside the model's directory {root} (pass mesh_root to "
                        "load_urdf to allow another directory)")
    for cand in inside:
        if cand.is_file():
            size = cand.stat().st_size
            if size > MAX_MESH_BYTES:
                raise URDFError(f"mesh file '{filename}' is {size} bytes, more than the {MAX_MESH_BYTES} allowed")
            return cand
    raise URDFError(f"mesh file '{filename}' not found (looked for {', '.join(str(c) for c in candidates)})")


def _check_geometry(geometry, where: str) -> tuple[str, dict]:
    """Validate a <geometry> element; return (kind, dims)."""
    shapes = [c for c in geometry if isinstance(c.tag, str)] if geometry is not None else []
    if len(shapes) != 1:
        raise URDFError(f"{where}: <geometry> must contain exactly one shape")
    shape = shapes[0]
    kind = shape.tag
    if kind == "box":
        dims = {"size": _numbers(shape, "size", 3, where + " <box>")}
    elif kind == "sphere":
        dims = {"radius": float(_numbers(shape, "radius", 1, where + " <sphere>")[0])}
    elif kind in ("cylinder", "capsule"):
        dims = {a: float(_numbers(shape, a, 1, f"{where} <{kind}>")[0]) for a in ("radius", "length")}
    elif kind == "mesh":
        if not shape.get("filename"):
            raise URDFError(f"{where} <mesh>: missing required attribute 'filename'")
        n = len(shape.get("scale", "1 1 1").replace(",", " ").split())
        dims = {"scale": _numbers(shape, "scale", n if n in (1, 3) else 3, where + " <mesh>", "1 1 1")}
    else:
        raise URDFError(f"{where}: unknown geometry <{kind}>")
    sizes = np.concatenate([np.atleast_1d(v) for k, v in dims.items() if not (kind == "capsule" and k == "length")])
    if np.any(sizes <= 0) or dims.get("length", 0.0) < 0:
        raise URDFError(f"{where}: <{kind}> sizes must be positive, got "
                        + ", ".join(f"{k}={v}" for k, v in dims.items()))
    return kind, dims


@dataclass
class _Checked:
    """What the validation pass learnt: the cleaned XML for yourdfpy and the structure of the tree."""

    xml: bytes
    root: str
    capsules: set[tuple[str, int]]   # (link, collision index) of capsules, handed to yourdfpy as cylinders


def _validate(text: bytes) -> _Checked:
    """Check the URDF document; return a cleaned copy (links' collisions and joints only) for yourdfpy."""
    try:
        robot = etree.fromstring(text, parser=etree.XMLParser(remove_blank_text=True, remove_comments=True))
    except etree.XMLSyntaxError as exc:
        raise URDFError(f"malformed URDF (not well-formed XML): {exc}") from exc
    if robot.tag != "robot":
        raise URDFError(f"the document's root element is <{robot.tag}>, expected <robot>")
    for child in list(robot):
        if child.tag not in ("link", "joint"):
            robot.remove(child)  # materials, transmissions, gazebo, ...: unused
    if not robot.get("name"):
        robot.set("name", "robot")

    links: list[str] = []
    capsules: set[tuple[str, int]] = set()
    for k, link in enumerate(robot.iterfind("link")):
        name = link.get("name")
        if not name:
            raise URDFError(f"<link> #{k} (line {link.sourceline}) has no 'name' attribute")
        if name in links:
            raise URDFError(f"link '{name}' is defined twice")
        links.append(name)
        for child in list(link):
            if child.tag != "collision":
                link.remove(child)  # visuals and inertials are not used
        for c, col in enumerate(link.iterfind("collision")):
            where = f"link '{name}' collision #{c}"
            _numbers(col.find("origin"), "xyz", 3, where + " <origin>", "0 0 0")
            _numbers(col.find("origin"), "rpy", 3, where + " <origin>", "0 0 0")
            kind, _ = _check_geometry(col.find("geometry"), where)
            if kind == "capsule":
                col.find("geometry").find("capsule").tag = "cylinder"
                capsules.add((name, c))
    if not links:
        raise URDFError("the URDF defines no <link>")
    if len(links) > MAX_LINKS:
        raise URDFError(f"the URDF defines {len(links)} links, more than the {MAX_LINKS} allowed")

    parent_of: dict[str, str] = {}
    joint_names: set[str] = set()
    children: dict[str, list[str]] = {n: [] for n in links}
    for k, joint in enumerate(robot.iterfind("joint")):
        name = joint.get("name")
        if not name:
            raise URDFError(f"<joint> #{k} (line {joint.sourceline}) has no 'name' attribute")
        if name in joint_names:
            raise URDFError(f"joint '{name}' is defined twice")
        joint_names.add(name)
        jtype = joint.get("type")
        if jtype in _UNSUPPORTED:
            raise URDFError(f"joint '{name}': joint type '{jtype}' is not supported")
        if jtype not in _MOVABLE and jtype != "fixed" and jtype not in _ROOT_ONLY:
            raise URDFError(f"joint '{name}': unknown joint type '{jtype}' "
                            "(expected revolute, continuous, prismatic or fixed)")
        ends = {}
        for end in ("parent", "child"):
            elem = joint.find(end)
            if elem is None or not elem.get("link"):
                raise URDFError(f"joint '{name}': missing <{end} link=...>")
            if elem.get("link") not in children:
                raise URDFError(f"joint '{name}': {end} link '{elem.get('link')}' is not defined")
            ends[end] = elem.get("link")
        if ends["child"] in parent_of:
            raise URDFError(f"joint '{name}': link '{ends['child']}' is already the child of joint "
                            f"'{parent_of[ends['child']]}' (kinematic loop)")
        parent_of[ends["child"]] = name
        children[ends["parent"]].append(ends["child"])
        _numbers(joint.find("origin"), "xyz", 3, f"joint '{name}' <origin>", "0 0 0")
        _numbers(joint.find("origin"), "rpy", 3, f"joint '{name}' <origin>", "0 0 0")
        if jtype in _MOVABLE:
            axis = _numbers(joint.find("axis"), "xyz", 3, f"joint '{name}' <axis>", "1 0 0")
            if np.linalg.norm(axis) < 1e-12:
                raise URDFError(f"joint '{name}': <axis> has zero length")
            limit = joint.find("limit")
            if limit is None and jtype != "continuous":
                raise URDFError(f"joint '{name}': a {jtype} joint needs a <limit>")
            if limit is not None:
                lo, hi = (_numbers(limit, a, 1, f"joint '{name}' <limit>", "0")[0] for a in ("lower", "upper"))
                for attr in ("effort", "velocity"):
                    if _numbers(limit, attr, 1, f"joint '{name}' <limit>")[0] < 0:
                        raise URDFError(f"joint '{name}': <limit> {attr}={limit.get(attr)} must be >= 0")
                if jtype != "continuous" and lo > hi:
                    raise URDFError(f"joint '{name}': <limit> lower {lo} > upper {hi}")
            dyn = joint.find("dynamics")
            for attr in ("damping", "friction"):
                if _numbers(dyn, attr, 1, f"joint '{name}' <dynamics>", "0")[0] < 0:
                    raise URDFError(f"joint '{name}': <dynamics> {attr}={dyn.get(attr)} must be >= 0")

    roots = [n for n in links if n not in parent_of]
    if not roots:
        raise URDFError("kinematic loop: every link is the child of a joint, there is no root link")
    if len(roots) > 1:
        raise URDFError(f"multiple root links ({', '.join(roots)}): all links must form one tree")
    seen, stack = set(), [roots[0]]
    while stack:
        seen.add(stack[-1])
        stack.extend(children[stack.pop()])
    if len(seen) != len(links):
        loop = [n for n in links if n not in seen]
        raise URDFError(f"links {', '.join(loop)} form a kinematic loop (not reachable from root '{roots[0]}')")
    root_is_empty = next(robot.find(f"link[@name='{roots[0]}']").iterfind("collision"), None) is None
    for joint in robot.iterfind("joint"):
        if joint.get("type") in _ROOT_ONLY and not (joint.find("parent").get("link") == roots[0] and root_is_empty
                                                    and len(children[roots[0]]) == 1):
            raise URDFError(f"joint '{joint.get('name')}': a 'floating' joint is only allowed from a root link "
                            "without geometry to its single child (use floating=True instead)")
    return _Checked(etree.tostring(robot), roots[0], capsules)


# ----------------------------------------------------------------------------------------------------------------
# loader


def _read(path_or_string) -> tuple[bytes, Path]:
    """(document bytes, directory for relative mesh paths) from a path or an XML string (at most
    ``MAX_URDF_BYTES``)."""
    if isinstance(path_or_string, bytes):
        text, base = path_or_string, Path.cwd()
    elif isinstance(path_or_string, str) and path_or_string.lstrip().startswith("<"):
        text, base = path_or_string.encode("utf-8"), Path.cwd()
    else:
        path = Path(os.fspath(path_or_string))
        if not path.is_file():
            raise URDFError(f"URDF file '{path}' not found")
        if path.stat().st_size > MAX_URDF_BYTES:
            raise URDFError(f"URDF file '{path}' is {path.stat().st_size} bytes, more than the {MAX_URDF_BYTES} "
                            "allowed")
        text, base = path.read_bytes(), path.resolve().parent
    if len(text) > MAX_URDF_BYTES:
        raise URDFError(f"the URDF is {len(text)} bytes, more than the {MAX_URDF_BYTES} allowed")
    return text, base


def _pose(origin) -> np.ndarray:
    return np.eye(4) if origin is None else np.asarray(origin, dtype=np.float64)


def _link_geoms(link, capsules: set[tuple[str, int]], base_dir: Path, mesh_root: Path | None = None) -> list[_Geom]:
    """The collision geoms of a yourdfpy link, in the link frame, at unit density."""
    geoms = []
    for c, col in enumerate(link.collisions):
        origin, g = _pose(col.origin), col.geometry
        if g.mesh is not None:
            try:
                path = _resolve_mesh(g.mesh.filename, base_dir, mesh_root)
            except URDFError as exc:
                raise URDFError(f"link '{link.name}': {exc}") from None
            geoms.append(_mesh_geom(link.name, path, g.mesh.scale, origin))
            continue
        if g.box is not None:
            kind, dims = "box", {"size": np.asarray(g.box.size, dtype=np.float64)}
        elif g.sphere is not None:
            kind, dims = "sphere", {"radius": float(g.sphere.radius)}
        else:
            kind = "capsule" if (link.name, c) in capsules else "cylinder"
            dims = {"radius": float(g.cylinder.radius), "length": float(g.cylinder.length)}
        gtype, half, vol, inertia = _primitive(kind, dims)
        geoms.append(_Geom(link.name, gtype, origin, half, vol, origin[:3, 3].copy(),
                           origin[:3, :3] @ inertia @ origin[:3, :3].T))
    return geoms


def load_urdf(path_or_string, density: float = 1000.0, floating: bool = True, mass_scale: float = 1.0,
              mesh_root=None) -> ModelSpec:
    """Build a ModelSpec from a URDF file path (str/PathLike) or an XML string/bytes.

    density: kg/m^3 of every collision geom; mass_scale multiplies every mass and inertia (not the volumes);
    floating: floating base (ROOT_FREE) or base welded to the world (ROOT_FIXED), unless the URDF's root is a
    geometry-less "world" link that says otherwise. Bodies follow the URDF's joint order (stably sorted so parents
    come first); relative mesh paths are resolved from the URDF's directory (the working directory for strings),
    and a mesh outside that directory (``..``, absolute, ``file://``) is refused unless it lies inside
    ``mesh_root``. Raises URDFError (a ValueError) naming the joint or link at fault; negative effort, velocity,
    damping or friction, documents over ``MAX_URDF_BYTES``, meshes over ``MAX_MESH_BYTES`` and more than
    ``MAX_LINKS`` links are refused. A body lighter than ``TINY_MASS_RATIO`` times its parent gets a
    ``UserWarning`` (its dynamics are ill-conditioned).
    """
    if not density > 0 or not mass_scale > 0:
        raise ValueError(f"density ({density}) and mass_scale ({mass_scale}) must be positive")
    text, base_dir = _read(path_or_string)
    checked = _validate(text)
    try:
        robot = yourdfpy.URDF.load(io.BytesIO(checked.xml), build_scene_graph=False, load_meshes=False,
                                   build_collision_scene_graph=False, load_collision_meshes=False).robot
    except Exception as exc:  # yourdfpy raises KeyError/ValueError/... on input the validation pass let through
        raise URDFError(f"yourdfpy could not parse the URDF: {exc!r}") from exc

    link_map = {link.name: link for link in robot.links}
    root_dir = None if mesh_root is None else Path(os.fspath(mesh_root))
    geoms = {name: _link_geoms(link, checked.capsules, base_dir, root_dir) for name, link in link_map.items()}
    child_joints: dict[str, list] = {name: [] for name in link_map}
    for joint in robot.joints:
        child_joints[joint.parent].append(joint)

    root, root_T = checked.root, np.eye(4)
    root_type = ROOT_FREE if floating and root != "world" else ROOT_FIXED
    first = child_joints[root]
    if not geoms[root] and len(first) == 1 and (first[0].type == "floating" or first[0].type == "fixed"
                                                 and root == "world"):
        root, root_T = first[0].child, _pose(first[0].origin)
        root_type = ROOT_FREE if first[0].type == "floating" else ROOT_FIXED

    # fold fixed joints: every link -> (owning body link, pose in that body's frame)
    owner, in_owner, movable, stack = {root: root}, {root: np.eye(4)}, [], [root]
    while stack:
        link = stack.pop()
        for joint in child_joints[link]:
            if joint.type == "fixed":
                owner[joint.child], in_owner[joint.child] = owner[link], in_owner[link] @ _pose(joint.origin)
            else:
                owner[joint.child], in_owner[joint.child] = joint.child, np.eye(4)
                movable.append(joint)
            stack.append(joint.child)

    # stable topological order of the movable joints: file order, parents first
    file_index = {joint.name: k for k, joint in enumerate(robot.joints)}
    waiting: dict[str, list] = {}
    for joint in movable:
        waiting.setdefault(owner[joint.parent], []).append(joint)
    order, ready = [], [(file_index[j.name], j.name, j) for j in waiting.get(root, [])]
    heapq.heapify(ready)
    while ready:
        joint = heapq.heappop(ready)[2]
        order.append(joint)
        for j in waiting.get(joint.child, []):
            heapq.heappush(ready, (file_index[j.name], j.name, j))

    body_links = [root] + [j.child for j in order]
    index = {name: i for i, name in enumerate(body_links)}
    nb = len(body_links)
    parent = np.full(nb, -1, dtype=np.int64)
    joint_type = np.full(nb, root_type, dtype=np.int64)
    joint_pos, joint_rot, joint_axis = np.zeros((nb, 3)), np.tile(np.eye(3), (nb, 1, 1)), np.zeros((nb, 3))
    lower, upper = np.full(nb, -np.inf), np.full(nb, np.inf)
    damping, friction, max_torque = np.zeros(nb), np.zeros(nb), np.zeros(nb)
    for i, joint in enumerate(order, start=1):
        parent[i] = index[owner[joint.parent]]
        joint_type[i] = _MOVABLE[joint.type]
        T = in_owner[joint.parent] @ _pose(joint.origin)
        joint_pos[i], joint_rot[i] = T[:3, 3], T[:3, :3]
        axis = np.asarray(joint.axis, dtype=np.float64)
        joint_axis[i] = axis / np.linalg.norm(axis)
        if joint.limit is not None:
            max_torque[i] = joint.limit.effort
            if joint.type != "continuous":
                lower[i], upper[i] = joint.limit.lower or 0.0, joint.limit.upper or 0.0
        else:
            max_torque[i] = np.inf
        if joint.dynamics is not None:
            damping[i] = float(joint.dynamics.damping or 0.0)
            friction[i] = float(joint.dynamics.friction or 0.0)

    body_geoms: list[list[_Geom]] = [[] for _ in range(nb)]
    for link in owner:
        body_geoms[index[owner[link]]].extend(g.moved(in_owner[link]) for g in geoms[link])
    mass, com, inertia = np.zeros(nb), np.zeros((nb, 3)), np.zeros((nb, 3, 3))
    for i, gs in enumerate(body_geoms):
        mass[i], com[i], inertia[i] = _combine(gs, density)
    mass, inertia = mass * mass_scale, inertia * mass_scale

    subtree = mass.copy()
    for i in range(nb - 1, 0, -1):
        subtree[parent[i]] += subtree[i]
    for i in range(nb):
        if subtree[i] == 0 and (i > 0 or root_type == ROOT_FREE):
            raise URDFError(f"link '{body_links[i]}' is massless and has no massive descendant "
                            "(no collision geometry): its dynamics would be singular")

    for i in range(1, nb):
        if 0 < mass[i] < TINY_MASS_RATIO * mass[parent[i]]:
            warnings.warn(f"link '{body_links[i]}' weighs {mass[i]:.3g} kg, less than {TINY_MASS_RATIO:g} times its "
                          f"parent '{body_links[parent[i]]}' ({mass[parent[i]]:.3g} kg): its joint's dynamics are "
                          "ill-conditioned", UserWarning, stacklevel=2)

    flat = [g for gs in body_geoms for g in gs]
    spec = ModelSpec(
        name=robot.name, body_names=body_links, joint_names=[""] + [j.name for j in order], parent=parent,
        joint_type=joint_type, joint_pos=joint_pos, joint_rot=joint_rot, joint_axis=joint_axis,
        joint_lower=lower, joint_upper=upper, joint_damping=damping, joint_friction=friction,
        joint_max_torque=max_torque, body_mass=mass, body_com=com, body_inertia=inertia,
        geom_body=np.array([i for i, gs in enumerate(body_geoms) for _ in gs], dtype=np.int64),
        geom_type=np.array([g.type for g in flat], dtype=np.int64),
        geom_pos=np.array([g.pose[:3, 3] for g in flat]).reshape(-1, 3),
        geom_rot=np.array([g.pose[:3, :3] for g in flat]).reshape(-1, 3, 3),
        geom_half=np.array([g.half for g in flat]).reshape(-1, 3),
        geom_volume=np.array([g.volume for g in flat], dtype=np.float64),
        geom_names=[g.link for g in flat], root_pos=root_T[:3, 3].copy(), root_rot=root_T[:3, :3].copy())
    spec.validate()
    return spec


def humanoid_spec(density: float = 1000.0, mass_scale: float = 1.0) -> ModelSpec:
    """The packaged 23-DoF box humanoid (24 bodies, floating torso root, head folded into the torso)."""
    return load_urdf(HUMANOID_URDF, density=density, floating=True, mass_scale=mass_scale)
