"""The ray tree of one camera sample: every ray the tracer follows for it, what each adds to the pixel, and
why the tree stops where it stops (the inspector of docs/ray-tree.md).

Nothing of the render changes to get it. integrator._trace takes a Recorder, which gives every ray its own
film row (its node id) between the stages: a ray a stage spawns (reflection, refraction, shadow ray,
probe) carries its parent's row in its `sample` field, which the recorder reads as the parent and then
replaces by the child's own row. A node's film row is then exactly the light the tracer added at that node
(emission and world it sees, light its shadow rays bring), and the sample's value in a render is the sum over
the tree. Which light a shadow ray serves, and which rays Max Depth and Min Contribution kept from being
traced, come from running the shading kernel again on the same hits with one thing changed (fewer lights,
the limits lifted): the random numbers are keyed by ray, not drawn in order, so those runs repeat the
render's rays exactly.

One pixel's tree is a few hundred nodes, so the recording is plain Python per node; a render never runs it.
"""
import inspect
import json
import math

import numpy as np

from . import bsdf, integrator, queues, shading, surface as columns, vector
from .camera import primary_rays
from .jit import kernel
from .scene import SceneError

# Node kinds: the rays the tree follows ...
CAMERA, REFLECTION, GLOSSY, REFRACTION, TRANSPARENT = "camera", "reflection", "glossy", "refraction", "transparent"
# ... and its leaves: shadow rays towards a lamp, towards a point drawn on an emissive surface, towards the world,
# and the diffuse lobe's rays that look for emissive surfaces
SHADOW, EMITTER, WORLD, PROBE = "shadow", "emitter", "world", "probe"
RAY_KINDS = (CAMERA, REFLECTION, GLOSSY, REFRACTION, TRANSPARENT)
LEAF_KINDS = (SHADOW, EMITTER, WORLD, PROBE)
# Why a ray's branch ends where it does (Node "cut")
CUT_NONE, CUT_ESCAPED, CUT_LIGHT = "none", "escaped", "light"
CUT_MAX_DEPTH, CUT_MIN_CONTRIBUTION, CUT_ROULETTE = "max depth", "min contribution", "roulette"
CUT_TOTAL_INTERNAL_REFLECTION = "total internal reflection"
CUT_LAYERS = "transparent layers"
CHANNELS = "RGB"

# What the lobes kernel writes per hit (columns of its output)
_COS, _FRESNEL, _ETA, _REFLECTANCE, _TRANSMISSION, _ROUGH = 0, 1, 4, 7, 10, 11
_LOBE_WIDTH = 12
_SHADE_ARGUMENTS = tuple(inspect.signature(shading.shade.py_func).parameters)


@kernel
def _hit_lobes(materials, surfaces, hits, directions, rows, count, schlick, rough_lobes, out):
    """What shading.shade makes of hits[j] of the rays rows[j] (directions (n, 3)), its Closure: out[j] =
    cos_theta, glass Fresnel (3), relative eta (3), specular reflectance (3), transmission weight, rough."""
    for j in range(count):
        row = surfaces[j]
        # the normals as shade takes them (a Normal Map or Bump, Bump Map Correction)
        wo = vector.neg(vector.load(directions, rows[j]))
        cos_o = shading.lobe_normals(row, vector.load(hits.geometric, j), vector.load(hits.shading, j),
                                     vector.load(hits.smooth, j), np.float64(hits.cos_o[j]), wo)[2]
        lobes = bsdf.closure(materials, row, np.int64(hits.material[j]), cos_o, hits.front[j], schlick, rough_lobes)
        out[j, _COS] = cos_o
        for c in range(3):
            out[j, _FRESNEL + c] = lobes.glass_fresnel[c]
            out[j, _ETA + c] = lobes.eta[c]
            out[j, _REFLECTANCE + c] = lobes.reflectance[c]
        out[j, _TRANSMISSION] = row[columns.TRANSMISSION]
        out[j, _ROUGH] = 1.0 if lobes.rough else 0.0


class _Overflow(Exception):
    """The tree has more nodes than the film rows made for it: traced again with more."""


def _vector(values):
    return [float(v) for v in values]


def _channels(values):
    """A per-channel value as one number where the channels agree."""
    values = np.asarray(values, np.float64)
    return float(values[0]) if np.all(values == values[0]) else _vector(values)


class Recorder:
    """Records the ray tree of one camera sample while integrator._trace traces it (see the module docstring).

    ctx: the integrator's _Context; sample: which of the pixel's stratified camera samples (0 .. Samples^2 - 1)
    is traced; centre: (origin, direction, tmax) of a camera ray that replaces it (its random numbers stay the
    sample's); capacity: film rows, the most nodes (_Overflow beyond).
    """

    def __init__(self, ctx, sample, centre=None, capacity=4096):
        self.ctx = ctx
        self.sample = sample
        self.centre = centre
        self.capacity = capacity
        self.nodes = []
        self.film = self.coverage = None

    # -- the hooks integrator._trace calls ----------------------------------------------------------------
    def start(self, rays):
        """The pixel's camera rays, made: keep only the chosen one, as node 0. Returns (rays, film, coverage)."""
        k = self.sample
        for field in rays:
            field[0] = field[k]
        if self.centre is not None:
            origin, direction, tmax = self.centre
            rays.origin[0], rays.direction[0], rays.tmax[0] = origin, direction, tmax
        rays = queues.head(rays, 1)
        self.film = np.zeros((self.capacity, 3), np.float64)
        self.coverage = np.zeros(self.capacity, np.float64)
        rays.sample[0] = self._add(None, CAMERA, 0, rays.origin[0], rays.direction[0], rays.throughput[0])
        return rays, self.film, self.coverage

    def intersected(self, rays, triangle, t):
        """What each ray of this bounce met: a triangle at t, nothing (-1) or a light with a size (-2)."""
        for r in range(len(rays.sample)):
            node = self.nodes[rays.sample[r]]
            node["triangle"] = int(triangle[r])
            node["t"] = float(t[r]) if triangle[r] >= 0 else None

    def shaded(self, params, strata, rays, rows, hits, surfaces, count, shadows, shadow_count, probes, probe_count):
        """A chunk of hits was shaded: record the hits, their shadow rays and probes (each its own row now),
        and what the hits would have spawned without Max Depth and Min Contribution."""
        ctx = self.ctx
        lobes = np.zeros((count, _LOBE_WIDTH), np.float64)
        _hit_lobes(ctx.tables.materials, surfaces, hits, rays.direction, rows, np.int64(count), bool(params.schlick),
                   bool(params.rough_lobes), lobes)
        for j in range(count):
            node = self.nodes[rays.sample[rows[j]]]
            node.update(position=hits.position[j].astype(np.float64), normal=hits.shading[j].astype(np.float64),
                        front=bool(hits.front[j]), material=int(hits.material[j]), lobes=lobes[j].copy())
        unlimited = params._replace(max_depth=np.iinfo(np.int32).max, min_contribution=0.0, roulette=0.0)
        potential = self._shade_again(unlimited, strata, rays, rows, hits, surfaces, count)[1]
        for i in range(len(potential.sample)):
            self.nodes[potential.sample[i]].setdefault("potential", []).append(dict(
                queue_kind=int(potential.kind[i]), depth=int(potential.depth[i]),
                sampled=float(potential.sampled[i]), direction=potential.direction[i].astype(np.float64),
                throughput=potential.throughput[i].astype(np.float64), escape=potential.escape[i].astype(np.float64)))
        if shadow_count:
            self._record_shadows(params, strata, rays, rows, hits, surfaces, count, shadows, shadow_count)
        if probe_count:
            self._record_probes(probes, probe_count)

    def spawned(self, rays):
        """The next bounce's rays: each a child of the ray in its sample field, given its own row."""
        for i in range(len(rays.sample)):
            parent = self.nodes[rays.sample[i]]
            depth = int(rays.depth[i])
            kind = int(rays.kind[i])
            if depth == parent["depth"]:
                name = TRANSPARENT            # through alpha: same depth, same direction
            elif kind == queues.RAY_TRANSMISSION:
                name = REFRACTION
            elif rays.sampled[i] > 0:
                name = GLOSSY                 # drawn from a GGX lobe
            else:
                name = REFLECTION
            rays.sample[i] = self._add(parent["id"], name, depth, rays.origin[i], rays.direction[i],
                                       rays.throughput[i], queue_kind=kind, sampled=float(rays.sampled[i]))

    # -- recording --------------------------------------------------------------------------------------
    def _add(self, parent, kind, depth, origin, direction, throughput, **fields):
        node_id = len(self.nodes)
        if node_id >= self.capacity:
            raise _Overflow()
        node = dict(id=node_id, parent=parent, kind=kind, depth=depth, origin=np.asarray(origin, np.float64),
                    direction=np.asarray(direction, np.float64), throughput=np.asarray(throughput, np.float64))
        node.update(fields)
        self.nodes.append(node)
        return node_id

    def _shade_again(self, params, strata, rays, rows, hits, surfaces, count, tables=None):
        """Run shading.shade on the chunk once more, into scratch film and queues: (its shadow rays' parents,
        the rays it spawned)."""
        ctx = self.ctx
        per_light = params.light_samples ** 2
        spawn = int(np.take(ctx.spawn_bound, hits.material[:count]).sum())
        arguments = dict(
            scene=ctx.tables if tables is None else tables, params=params, strata=strata, rays=rays, rows=rows,
            hits=hits, surfaces=surfaces, count=count, film=np.zeros_like(self.film),
            coverage=np.zeros_like(self.coverage), passes=False, depth_pass=np.zeros(1),
            normal_pass=np.zeros((1, 3), np.float32), camera_position=ctx.camera_position, forward=ctx.forward,
            shadows=queues.shadow_queue(count * max(ctx.shadow_bound(params), 1)),
            probes=queues.probe_queue(count * per_light), spawned=queues.ray_queue(max(spawn, 1)),
            emitted=queues.emitted_queue(count * per_light), cursor=np.zeros(4, np.int64))
        missing = set(_SHADE_ARGUMENTS) - set(arguments)
        if missing:
            raise RuntimeError(f"internal error: tracer.raytree does not know shading.shade's {sorted(missing)}")
        shading.shade(*(arguments[name] for name in _SHADE_ARGUMENTS))
        cursor = arguments["cursor"]
        return (arguments["shadows"].sample[:cursor[0]].copy(),
                queues.copy(queues.head(arguments["spawned"], int(cursor[2]))))

    def _record_shadows(self, params, strata, rays, rows, hits, surfaces, count, shadows, shadow_count):
        """Shadow rays [0, shadow_count) of the chunk: which light each serves, what blocks it; own rows."""
        ctx = self.ctx
        parents = shadows.sample[:shadow_count].copy()
        # Each hit pushes its shadow rays together: lamps in order, then emitter points, then the world. Runs
        # with the first l lamps only (no emitters, no world) count each hit's rays of lamps 0..l-1.
        lamps = ctx.tables.lights
        quiet = params._replace(env_sampling=False, emitter_light=False)
        lamp_ends = []
        for count_lights in range(1, len(lamps.kind) + 1):
            prefix = type(lamps)(*(np.ascontiguousarray(field[:count_lights]) for field in lamps))
            found = self._shade_again(quiet, strata, rays, rows, hits, surfaces, count,
                                      ctx.tables._replace(lights=prefix))[0]
            lamp_ends.append(np.bincount(found, minlength=len(self.nodes)))
        emitter_end = np.bincount(self._shade_again(params._replace(env_sampling=False), strata, rays, rows, hits,
                                                    surfaces, count)[0], minlength=len(self.nodes))
        blocker, blocker_t, _, _, _ = ctx.accel.intersect(shadows.origin[:shadow_count],
                                                          shadows.direction[:shadow_count],
                                                          shadows.tmax[:shadow_count])
        position = {}
        for i in range(shadow_count):
            parent = int(parents[i])
            q = position.get(parent, 0)
            position[parent] = q + 1
            light = next((index for index, ends in enumerate(lamp_ends) if q < ends[parent]), None)
            kind = SHADOW if light is not None else (EMITTER if q < emitter_end[parent] else WORLD)
            reach = float(shadows.tmax[i])
            shadows.sample[i] = self._add(
                parent, kind, self.nodes[parent]["depth"], shadows.origin[i], shadows.direction[i],
                self.nodes[parent]["throughput"], light=light, reach=reach if reach < 1e29 else None,
                carried=shadows.light[i].astype(np.float64),
                blocker=int(blocker[i]) if blocker[i] >= 0 else None,
                blocker_t=float(blocker_t[i]) if blocker[i] >= 0 else None)

    def _record_probes(self, probes, probe_count):
        found, found_t, _, _, _ = self.ctx.accel.intersect(probes.origin[:probe_count], probes.direction[:probe_count],
                                                           np.full(probe_count, np.inf, np.float32))
        for i in range(probe_count):
            parent = int(probes.sample[i])
            probes.sample[i] = self._add(parent, PROBE, self.nodes[parent]["depth"], probes.origin[i],
                                         probes.direction[i], probes.weight[i], triangle=int(found[i]),
                                         t=float(found_t[i]) if found[i] >= 0 else None)

    # -- the tree ---------------------------------------------------------------------------------------
    def tree(self, scene, settings, pixel, sample, value=None):
        """The recorded tree as a RayTree."""
        return RayTree(self.nodes[:], self.film[:len(self.nodes)].copy(), scene, settings, pixel, sample, value)


class RayTree:
    """One camera sample's ray tree.

    nodes: dicts in the order the tracer made them (a parent before its children; node 0 the camera ray), with
    the fields docs/ray-tree.md lists; value (3,): the sum over the tree, the sample's value; render_value (3,):
    the same camera sample in an ordinary trace of the pixel (None for the pixel centre, which no render
    traces). pixel (x, y) from the top left; sample: the stratified sample, or None for the pixel centre.
    object_names (triangle -> name) and light_names (lamp row -> name): what a caller that knows the scene's
    objects fills in (the add-on); the exported scene itself has material names only.
    """

    def __init__(self, records, film, scene, settings, pixel, sample, render_value=None):
        self.pixel, self.sample, self.settings = tuple(pixel), sample, settings
        self.render_value = None if render_value is None else np.asarray(render_value, np.float64)
        self.material_names = [str(name) for name in scene.materials.names]
        self.material_index = scene.mesh.material_index
        self.object_names = {}
        self.light_names = {}
        self.nodes = []
        for record in records:
            self.nodes.append(self._node(record, film[record["id"]]))
        for node in self.nodes[1:]:
            self.nodes[node["parent"]]["children"].append(node["id"])
        # a subtree's radiance, from the leaves up (a child is always made after its parent)
        for node in reversed(self.nodes[1:]):
            parent = self.nodes[node["parent"]]
            parent["radiance"] = parent["radiance"] + node["radiance"]
        for record, node in zip(records, self.nodes):
            self._cut(record, node)
        self.value = self.nodes[0]["radiance"].copy()

    @property
    def root(self):
        return self.nodes[0]

    def children(self, node):
        return [self.nodes[child] for child in node["children"]]

    def _material_of(self, triangle):
        return self.material_names[int(self.material_index[triangle])]

    def _node(self, record, direct):
        kind = record["kind"]
        direct = np.asarray(direct, np.float64)
        node = dict(id=record["id"], parent=record["parent"], kind=kind, depth=record["depth"],
                    origin=record["origin"], direction=record["direction"], hit=None, distance=None,
                    triangle=None, object=None, material=None, front=None, cos_theta=None, eta=None, fresnel=None,
                    reflectance=None, channel=None, weight=None, throughput=record["throughput"], direct=direct,
                    radiance=direct.copy(), cut=CUT_NONE, total_internal_reflection=False, cut_rays=[],
                    children=[])
        parent = self.nodes[record["parent"]] if record["parent"] is not None else None
        if kind in (SHADOW, EMITTER, WORLD):
            carried = record["carried"]
            # a shadow ray carries its hit's light from the lamp, emitter point or world direction, if it gets
            # through (the throughput up to its hit already in it)
            node.update(light=record["light"], reach=record["reach"], carried=carried,
                        blocked=float(1.0 - np.max(direct) / np.max(carried)) if np.max(carried) > 0 else 0.0,
                        blocker=None, throughput=parent["throughput"])
            if record["blocker"] is not None:
                node["blocker"] = dict(triangle=record["blocker"], distance=record["blocker_t"],
                                       hit=record["origin"] + record["direction"] * record["blocker_t"],
                                       material=self._material_of(record["blocker"]), object=None)
            if record["reach"] is not None:
                node["hit"] = record["origin"] + record["direction"] * record["reach"]
                node["distance"] = record["reach"]
            return node
        triangle = record.get("triangle")
        if triangle is not None and triangle >= 0:
            node.update(triangle=triangle, distance=record["t"], material=self._material_of(triangle),
                        hit=record["origin"] + record["direction"] * record["t"])
        if kind == PROBE:
            return node
        if parent is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                node["weight"] = np.where(parent["throughput"] > 0, record["throughput"] / parent["throughput"], 0.0)
        if "lobes" in record:
            lobes = record["lobes"]
            node.update(hit=record["position"], normal=record["normal"], front=record["front"],
                        cos_theta=float(lobes[_COS]), reflectance=lobes[_REFLECTANCE:_REFLECTANCE + 3].copy())
            if lobes[_TRANSMISSION] > 0:
                node["eta"] = _channels(lobes[_ETA:_ETA + 3])
                node["fresnel"] = _channels(lobes[_FRESNEL:_FRESNEL + 3])
        if kind == REFRACTION and isinstance(parent["eta"], list):
            # where the IOR differs per channel, each channel refracts on a ray of its own
            node["channel"] = CHANNELS[int(np.argmax(record["throughput"]))]
        return node

    def _cut(self, record, node):
        """Why node's branch ends (node["cut"]), and the rays Max Depth, Min Contribution and Roulette kept
        from being traced (node["cut_rays"]): those its hit spawns with the limits lifted that it did not spawn.
        A child that went on by roulette carries Roulette in the strongest channel of its weight or its escape
        weight (node["rouletted"]: the factor both were multiplied by)."""
        if node["kind"] not in RAY_KINDS:
            return
        triangle = record.get("triangle")
        if triangle is None:
            node["cut"] = CUT_LAYERS          # left in the queue when the bounce loop ended
            return
        if triangle < 0:
            node["cut"] = CUT_ESCAPED if triangle == -1 else CUT_LIGHT
            return
        settings = self.settings
        actual = [child for child in self.children(node) if child["kind"] in RAY_KINDS]
        taken = 0
        for ray in record.get("potential", []):
            strongest = max(np.max(ray["throughput"]), np.max(ray["escape"]))
            if taken < len(actual):
                child = actual[taken]
                same = child["depth"] == ray["depth"] and np.array_equal(child["direction"], ray["direction"])
                if same and np.array_equal(child["throughput"], ray["throughput"]):
                    taken += 1
                    continue
                if same and 0.0 < strongest < settings.roulette and np.allclose(
                        child["throughput"], ray["throughput"] * (settings.roulette / strongest), rtol=1e-5):
                    child["rouletted"] = float(settings.roulette / strongest)
                    taken += 1
                    continue
            if node["depth"] >= settings.max_depth:
                reason = CUT_MAX_DEPTH
            elif np.max(ray["throughput"]) < settings.min_contribution:
                reason = CUT_MIN_CONTRIBUTION
            elif strongest < settings.roulette:
                reason = CUT_ROULETTE
            else:
                reason = "other"
            name = REFRACTION if ray["queue_kind"] == queues.RAY_TRANSMISSION else (
                GLOSSY if ray["sampled"] > 0 else REFLECTION)
            node["cut_rays"].append(dict(kind=name, direction=ray["direction"], throughput=ray["throughput"],
                                         reason=reason))
        if taken != len(actual):
            raise RuntimeError(f"internal error: ray {node['id']}'s children are not among the rays its hit spawns "
                               "without limits")
        lobes = record["lobes"]
        if lobes[_TRANSMISSION] > 0 and not (lobes[_ROUGH] and settings.glossy_samples > 0):
            # sharp glass beyond the critical angle of every channel the ray carries: nothing refracts
            cos, eta = lobes[_COS], lobes[_ETA:_ETA + 3]
            carried = node["throughput"] > 0
            node["total_internal_reflection"] = bool(np.any(carried) and np.all(
                ((1.0 - cos * cos) >= eta * eta)[carried]))
        reasons = [ray["reason"] for ray in node["cut_rays"]]
        for reason in (CUT_MAX_DEPTH, CUT_MIN_CONTRIBUTION, CUT_ROULETTE):
            if reason in reasons:
                node["cut"] = reason
                return
        if node["total_internal_reflection"]:
            node["cut"] = CUT_TOTAL_INTERNAL_REFLECTION
        elif reasons:
            node["cut"] = reasons[0]

    # -- output -----------------------------------------------------------------------------------------
    def node_dict(self, node):
        """node as plain JSON types, its children nested."""
        out = {}
        for key, value in node.items():
            if key == "children":
                continue
            if key == "triangle" and value is not None and value in self.object_names:
                out["object"] = self.object_names[value]
            out[key] = _plain(value)
        if node.get("kind") in (SHADOW, EMITTER, WORLD):
            out["light_name"] = self.light_names.get(node["light"]) if node["light"] is not None else None
            if node["blocker"] is not None:
                out["blocker"]["object"] = self.object_names.get(node["blocker"]["triangle"])
        if out.get("object") is None and node.get("triangle") is not None:
            out["object"] = self.object_names.get(node["triangle"])
        out["children"] = [self.node_dict(child) for child in self.children(node)]
        return out

    def to_dict(self):
        settings = self.settings
        return dict(
            format="whitted-ray-tree", version=1, pixel=list(self.pixel),
            sample="centre" if self.sample is None else self.sample, value=_vector(self.value),
            render_value=None if self.render_value is None else _vector(self.render_value),
            nodes=len(self.nodes),
            settings=dict(samples=settings.samples, max_depth=settings.max_depth,
                          min_contribution=settings.min_contribution, roulette=settings.roulette,
                          fresnel=settings.fresnel,
                          shadows=settings.shadows, light_samples=settings.light_samples,
                          env_samples=settings.env_samples, glossy_samples=settings.glossy_samples),
            tree=self.node_dict(self.root))

    def to_json(self, indent=1):
        return json.dumps(self.to_dict(), indent=indent)

    def text(self, every_shadow_ray=False):
        """The tree as indented text, one line per ray; a hit's shadow rays of one kind (and lamp) on one line
        unless every_shadow_ray."""
        where = "the pixel centre" if self.sample is None else f"sample {self.sample}"
        lines = [f"pixel ({self.pixel[0]}, {self.pixel[1]}) from the top left, {where}: value {_rgb(self.value)}"
                 f" (the sum over {len(self.nodes)} rays)"]
        if self.render_value is not None:
            lines.append(f"  the same sample in a render: {_rgb(self.render_value)}")
        lines.append(f"  Max Depth {self.settings.max_depth}, Min Contribution {self.settings.min_contribution:g}, "
                     f"Roulette {self.settings.roulette:g}, Fresnel {self.settings.fresnel}")
        self._text(self.root, "", "", lines, every_shadow_ray)
        return "\n".join(lines) + "\n"

    def table(self):
        """One row per node (every shadow ray too), in the order the tracer made them, as aligned text."""
        header = ("id", "parent", "kind", "depth", "hit", "cos", "eta", "F", "weight", "throughput", "radiance",
                  "cut")
        rows = []
        for node in self.nodes:
            kind = node["kind"] + (f" {node['channel']}" if node["channel"] else "")
            if node["kind"] in (SHADOW, EMITTER, WORLD):
                target = self._light_label(node["light"]) if node["kind"] == SHADOW else node["kind"]
                blocker = node["blocker"]
                hit = target + ("" if node["blocked"] <= 0.0 else
                                f", blocked by{self._object_label(blocker['triangle'])} [{blocker['material']}]"
                                if blocker is not None else ", blocked")
                cut = "blocked" if node["blocked"] >= 1.0 else "none" if node["blocked"] <= 0.0 else \
                    f"{node['blocked']:.0%} blocked"
            else:
                hit = "-" if node["material"] is None else (self._object_label(node["triangle"]).strip() + " [" +
                                                           node["material"] + "]").strip()
                cut = node["cut"]
            rows.append((str(node["id"]), "-" if node["parent"] is None else str(node["parent"]), kind,
                         str(node["depth"]), hit, "-" if node["cos_theta"] is None else f"{node['cos_theta']:.4f}",
                         "-" if node["eta"] is None else _short(node["eta"]),
                         "-" if node["fresnel"] is None else _short(node["fresnel"]),
                         "-" if node["weight"] is None else _rgb(node["weight"]), _rgb(node["throughput"]),
                         _rgb(node["radiance"]), cut))
        widths = [max(len(row[c]) for row in rows + [header]) for c in range(len(header))]
        return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip()
                         for row in [header] + rows) + "\n"

    def _text(self, node, first, rest, lines, every_shadow_ray):
        lines.append(first + self.describe(node))
        children = self.children(node)
        groups = []
        for child in children:
            if child["kind"] in LEAF_KINDS and not every_shadow_ray:
                key = (child["kind"], child.get("light"))
                if groups and isinstance(groups[-1], list) and groups[-1][0] == key:
                    groups[-1][1].append(child)
                    continue
                groups.append([key, [child]])
            else:
                groups.append(child)
        for index, group in enumerate(groups):
            last = index == len(groups) - 1
            head, tail = rest + ("`- " if last else "|- "), rest + ("   " if last else "|  ")
            if isinstance(group, list):
                lines.append(head + self.describe_leaves(group[1]))
            else:
                self._text(group, head, tail, lines, every_shadow_ray)

    def _light_label(self, light):
        name = self.light_names.get(light)
        return f"light {light}" + (f" '{name}'" if name else "")

    def _object_label(self, triangle):
        name = self.object_names.get(triangle)
        return f" '{name}'" if name else ""

    def describe(self, node):
        """One line about one node."""
        kind = node["kind"]
        parts = [f"#{node['id']} {kind}" + (f" {node['channel']}" if node["channel"] else "")]
        if kind in (SHADOW, EMITTER, WORLD):
            parts.append(self._light_label(node["light"]) if kind == SHADOW else kind)
            parts.append("blocked" if node["blocked"] >= 1.0 else
                         "unblocked" if node["blocked"] <= 0.0 else f"{node['blocked']:.0%} blocked")
            if node["blocker"] is not None and node["blocked"] > 0:
                blocker = node["blocker"]
                parts.append(f"by{self._object_label(blocker['triangle'])} [{blocker['material']}] at "
                             f"{blocker['distance']:.4g}")
            parts.append(f"L {_rgb(node['direct'])}")
            return "  ".join(parts)
        parts.append(f"d{node['depth']}")
        if node["weight"] is not None:
            parts.append(f"weight {_rgb(node['weight'])}")
        parts.append(f"T {_rgb(node['throughput'])}")
        if node.get("rouletted"):
            parts.append(f"(roulette: went on x{node['rouletted']:.3g})")
        if node["hit"] is not None:
            parts.append(f"hit{self._object_label(node['triangle'])} [{node['material']}] at {_point(node['hit'])} "
                         f"t {node['distance']:.4g}")
            if node["cos_theta"] is not None:
                parts.append(f"cos {node['cos_theta']:.4f}" + ("" if node["front"] else " (inside)"))
            if node["eta"] is not None:
                parts.append(f"eta {_short(node['eta'])}  F {_short(node['fresnel'])}")
        if np.any(node["direct"] != 0):
            parts.append(f"own {_rgb(node['direct'])}")
        parts.append(f"L {_rgb(node['radiance'])}")
        if node["cut"] != CUT_NONE:
            cut = f"cut: {node['cut']}"
            if node["cut_rays"]:
                cut += " (" + ", ".join(f"{ray['kind']} {np.max(ray['throughput']):.3g}" for ray in node["cut_rays"]) \
                       + " not traced)"
            parts.append(cut)
        return "  ".join(parts)

    def describe_leaves(self, leaves):
        """One line about a hit's shadow rays of one kind and lamp, or its probes."""
        first = leaves[0]
        kind = first["kind"]
        total = np.sum([leaf["direct"] for leaf in leaves], axis=0)
        ids = f"#{first['id']}" + (f"-{leaves[-1]['id']}" if len(leaves) > 1 else "")
        if kind == PROBE:
            found = sum(1 for leaf in leaves if np.any(leaf["direct"] > 0))
            return f"{ids} {len(leaves)} probe{'s' if len(leaves) > 1 else ''}: {found} found emission  L {_rgb(total)}"
        what = f" to {self._light_label(first['light'])}" if kind == SHADOW else ""
        through = sum(1 for leaf in leaves if leaf["blocked"] <= 0.0)
        blocked = sum(1 for leaf in leaves if leaf["blocked"] >= 1.0)
        counts = f"{through} unblocked" + (f", {blocked} blocked" if blocked else "") + (
            f", {len(leaves) - through - blocked} partly" if len(leaves) - through - blocked else "")
        blockers = sorted({(leaf["blocker"]["material"], self._object_label(leaf["blocker"]["triangle"]))
                           for leaf in leaves if leaf["blocked"] > 0 and leaf["blocker"] is not None})
        by = (" by " + ", ".join(f"{obj.strip()} [{material}]".strip() for material, obj in blockers)) if blockers else ""
        return f"{ids} {len(leaves)} {kind} ray{'s' if len(leaves) > 1 else ''}{what}: {counts}{by}  L {_rgb(total)}"


def _plain(value):
    if isinstance(value, np.ndarray):
        return [float(v) for v in value.ravel()]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_plain(item) for item in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _rgb(values):
    return " ".join(f"{v:.4g}" for v in np.asarray(values, np.float64))


def _point(values):
    return "(" + ", ".join(f"{v:.4g}" for v in values) + ")"


def _short(value):
    return f"{value:.4f}" if not isinstance(value, list) else "(" + ", ".join(f"{v:.4f}" for v in value) + ")"


# -- the driver ---------------------------------------------------------------------------------------------

class PixelTracer:
    """Traces single camera samples of a scene with settings (default: the scene's), sharing the render's
    set-up (BVH, tables) between pixels. capacity: the film rows a tree starts with (grown as it needs)."""

    def __init__(self, scene, settings=None, capacity=4096):
        self.scene = scene
        self.settings = settings or scene.settings
        self.capacity = capacity
        self.ctx = integrator._Context(scene, self.settings)
        settings = self.settings
        self.params, self.strata = self.ctx.pass_params(settings.light_samples, settings.env_samples,
                                                        settings.glossy_samples, settings.samples ** 2)

    def _check(self, x, y, sample):
        camera, samples = self.scene.camera, self.settings.samples
        if not (0 <= x < camera.width and 0 <= y < camera.height):
            raise SceneError(f"pixel ({x}, {y}) lies outside the {camera.width} x {camera.height} frame")
        if sample is not None and not 0 <= sample < samples * samples:
            raise SceneError(f"sample {sample}: a pixel has {samples * samples} stratified samples at Samples "
                             f"{samples} (0 to {samples * samples - 1})")

    def samples(self, x, y):
        """(Samples^2, 3) float64: the values of pixel (x, y)'s camera samples (x from the left, y from the top)
        in an ordinary trace, before adaptive supersampling adds to the pixel; row k is stratified sample k."""
        self._check(x, y, None)
        film, _, _, _ = integrator._trace(self.ctx, np.array([x]), np.array([self.scene.camera.height - 1 - y]),
                                          self.settings.samples, 0, self.params, self.strata,
                                          integrator._new_counts(), False)
        return film.copy()

    def trace(self, x, y, sample=None):
        """The RayTree of one camera sample of pixel (x, y), x from the left and y from the top (as an image
        viewer counts). sample: which of the pixel's Samples^2 stratified camera samples (k = column + Samples x
        row, rows from the bottom of the pixel, as the render numbers them), or None: a ray through the pixel's
        centre (with sample 0's light, world and glossy samples)."""
        x, y = int(x), int(y)
        self._check(x, y, sample)
        row = self.scene.camera.height - 1 - y
        centre = None
        if sample is None:
            origin, direction, tmax, _ = primary_rays(self.scene.camera, [x + 0.5], [row + 0.5])
            centre = (origin[0], direction[0], tmax[0])
        capacity = self.capacity
        while True:
            recorder = Recorder(self.ctx, 0 if sample is None else int(sample), centre, capacity)
            try:
                integrator._trace(self.ctx, np.array([x]), np.array([row]), self.settings.samples, 0, self.params,
                                  self.strata, integrator._new_counts(), False, recorder=recorder)
            except _Overflow:
                capacity *= 4
                continue
            break
        value = None if sample is None else self.samples(x, y)[sample]
        return recorder.tree(self.scene, self.settings, (x, y), sample, value)


def trace_pixel(scene, x, y, sample=None, settings=None):
    """PixelTracer(scene, settings).trace(x, y, sample): the RayTree of one camera sample of pixel (x, y) (x from
    the left, y from the top)."""
    return PixelTracer(scene, settings).trace(x, y, sample)
