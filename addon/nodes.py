"""Shader node graphs -> per-hit material programs (tracer.programs), the export half of issue 21.

The value feeding a socket becomes an expression graph (Expr) over the VM's opcodes; constant subgraphs
fold as they are built, with tracer.programs.fold (the VM's own code), so a material made of constants
ends as constants and costs nothing per hit. What is left of each surface channel is emitted as one
program per material (emit_program): one register per graph node, each instruction tagged with the
channels that depend on it.
"""
import numpy as np

from .. import tracer
from ..tracer import programs
from ..tracer.programs import math_param
from ..tracer.scene import (BLEND, BUMP_CENTER, BUMP_DX, BUMP_DY, COLOR_SPACES, INPUT_BACKFACING, INPUT_GENERATED,
                            INPUT_INCOMING, INPUT_NORMAL, INPUT_OBJECT, INPUT_OBJECT_NORMAL, INPUT_POSITION,
                            INPUT_REFLECTION, INPUT_TRUE_NORMAL, MAP_RANGE_LINEAR, MAP_RANGE_SMOOTHERSTEP,
                            MAP_RANGE_SMOOTHSTEP, MAP_RANGE_STEPPED, MAPPING_NORMAL, MAPPING_POINT, MAPPING_TEXTURE,
                            MAPPING_VECTOR, NORMAL_MAP_BLENDER_OBJECT, NORMAL_MAP_BLENDER_WORLD, NORMAL_MAP_OBJECT,
                            NORMAL_MAP_TANGENT, NORMAL_MAP_WORLD, OP_AFFINE, OP_ATTRIBUTE, OP_BUMP, OP_CHECKER,
                            OP_COLOR_SPACE, OP_COMBINE, OP_COMPONENT, OP_CONST, OP_FRESNEL, OP_HSV, OP_IMAGE,
                            OP_INPUT, OP_LAYER_WEIGHT, OP_MAP_RANGE, OP_MAPPING, OP_MATH, OP_MIX, OP_MIX_COLOR,
                            OP_NORMAL_MAP, OP_RAMP, OP_UV, OP_VECTOR_MATH, RAMP_SIZE, VECTOR_MATH)

# Rec.709 luminance, Blender's default scene-linear coefficients (Cycles' colour-to-float conversion).
LUMINANCE = (0.2126, 0.7152, 0.0722)
# opcodes whose result depends on the hit: never folded
_READS_HIT = {OP_INPUT, OP_UV, OP_ATTRIBUTE, OP_IMAGE, OP_FRESNEL, OP_LAYER_WEIGHT, OP_NORMAL_MAP, OP_BUMP}
_FLOAT, _VECTOR, _COLOR = "float", "vector", "color"
_KIND_OF_SOCKET = {"VALUE": _FLOAT, "INT": _FLOAT, "BOOLEAN": _FLOAT, "VECTOR": _VECTOR, "RGBA": _COLOR}


class Expr:
    """A value of the node graph: a constant (op None, value (4,) float32) or an instruction on up to four
    other Exprs (args), with its param and what the param still needs at emission (data: ("texture", row),
    ("uv", name), ("attribute", name), ("tangent", name), ("ramp", table), ("matrix", (3, 4))).
    width: 1 (a float in .x), 3 (a vector or colour) or 4 (RGBA)."""
    __slots__ = ("op", "args", "param", "width", "value", "data", "low", "high")

    def __init__(self, op, args, param, width, value=None, data=None, low=-np.inf, high=np.inf):
        self.op, self.args, self.param, self.width, self.value, self.data = op, args, param, width, value, data
        # bounds of every component (what lets clamps of values already in range go)
        self.low, self.high = low, high

    @property
    def constant(self):
        return self.op is None

    def is_value(self, number):
        return self.op is None and bool(np.all(self.value[:self.width] == number))


class Graph:
    """Builds Exprs for one material: shares equal nodes, folds constants, records the mesh attributes read."""

    def __init__(self):
        self._nodes = {}
        self.reads = set()          # ("uv", name), ("attribute", name), ("tangent", name), ("generated",), ("object",)

    # -- construction ------------------------------------------------------------------------------
    def const(self, values, width=None):
        values = np.atleast_1d(np.asarray(values, np.float64)).reshape(-1)
        width = len(values) if width is None else width
        value = np.zeros(4, np.float32)
        value[:min(len(values), 4)] = values[:4]
        if len(values) == 1 and width > 1:
            value[:width] = values[0]
        key = (None, width, value.tobytes())
        node = self._nodes.get(key)
        if node is None:
            node = self._nodes[key] = Expr(None, (), 0, width, value=value, low=float(value[:width].min()),
                                           high=float(value[:width].max()))
        return node

    def node(self, op, a=None, b=None, c=None, d=None, param=0, width=3, data=None):
        args = (a, b, c, d)
        if op not in _READS_HIT and all(arg is None or arg.constant for arg in args):
            return self.const(self._fold(op, args, param, data), width)
        data_key = None if data is None else (data[0], np.asarray(data[1]).tobytes() if data[0] in ("ramp", "matrix")
                                               else data[1])
        key = (op, width, param, data_key, tuple(id(arg) if arg is not None else None for arg in args))
        node = self._nodes.get(key)
        if node is None:
            node = self._nodes[key] = Expr(op, args, param, width, data=data)
            node.low, node.high = _bounds(node, self.texture_bounds)
        return node

    texture_bounds = staticmethod(lambda row: (0.0, np.inf))

    @staticmethod
    def _fold(op, args, param, data):
        simple = _fold_simple(op, args, param)
        if simple is not None:
            return simple
        constants = ramps = None
        if data is not None and data[0] == "ramp":
            ramps, param = np.asarray(data[1], np.float32)[None], param & ~0xffffff
        elif data is not None and data[0] == "matrix":
            constants, param = np.asarray(data[1], np.float32).reshape(3, 4), param & ~0xffffff
        return programs.fold(op, [None if arg is None else arg.value for arg in args], param, constants, ramps)

    def leaf(self, op, kind, offset=BUMP_CENTER, filter_width=None, data=None, reads=None, width=3):
        """A hit input (OP_INPUT / OP_UV / OP_ATTRIBUTE), at a bump offset when asked."""
        if reads is not None:
            self.reads.add(reads)
        return self.node(op, a=filter_width if offset != BUMP_CENTER else None, param=kind | offset << 8,
                         width=width, data=data)

    # -- arithmetic (folds; drops multiplications by one and additions of zero) ------------------------
    def math(self, operation, a, b=None, c=None, width=None, clamp=False):
        # colours are 3 wide: an RGBA lookup's alpha takes part only when a width of 4 is asked for
        width = width or min(3, max(arg.width for arg in (a, b, c) if arg is not None))
        if not clamp:
            simpler = self._simplified(operation, a, b, width)
            if simpler is not None:
                return simpler
        param = math_param(operation, width, clamp, *((arg is not None and arg.width == 1 and width > 1)
                                                     for arg in (a, b, c)))
        return self.node(OP_MATH, a, b, c, param=param, width=width)

    def _simplified(self, operation, a, b, width):
        def same(x):
            return x if x.width == width or (x.width == 4 and width == 3) else None
        if operation == "MULTIPLY":
            if a.is_value(0) or b.is_value(0):
                return self.const(0.0, width)
            if a.is_value(1):
                return same(b)
            if b.is_value(1):
                return same(a)
        if operation == "ADD":
            if a.is_value(0):
                return same(b)
            if b.is_value(0):
                return same(a)
        if operation in ("SUBTRACT", "DIVIDE") and b.is_value(0 if operation == "SUBTRACT" else 1):
            return same(a)
        return None

    def add(self, a, b):
        return self.math("ADD", a, b)

    def sub(self, a, b):
        return self.math("SUBTRACT", a, b)

    def mul(self, a, b):
        return self.math("MULTIPLY", a, b)

    def div(self, a, b):
        """Blender's safe division: 0 where b is 0."""
        return self.math("DIVIDE", a, b)

    def maximum(self, a, b):
        return self.math("MAXIMUM", a, b)

    def clamp01(self, a):
        if a.low >= 0 and a.high <= 1:
            return a
        return self.math("ADD", a, self.const(0.0), clamp=True)

    def nonnegative(self, a):
        """max(a, 0), unless a cannot be negative."""
        return a if a.low >= 0 else self.maximum(a, self.const(0.0, a.width))

    def ratio(self, numerator, denominator):
        """numerator / denominator where only the values at denominator > 0 matter (a lobe's colour per unit
        of its weight): (x * d) / d is x."""
        if numerator.op == OP_MATH and numerator.param & 0xff == tracer.scene.MATH["MULTIPLY"] \
                and not numerator.param & 0x400:
            a, b = numerator.args[:2]
            for mine, other in ((a, b), (b, a)):
                if mine is denominator and other.width >= numerator.width:
                    return other
        return self.div(numerator, denominator)

    def select(self, condition, when_positive, otherwise):
        """when_positive where condition > 0, else otherwise (per component)."""
        if condition.constant:
            return when_positive if condition.value[0] > 0 else otherwise
        return self.math("SELECT", condition, when_positive, otherwise)

    def splat(self, a, width=3):
        if a.width == width or (a.width == 4 and width == 3):
            return a
        return self.node(OP_COMPONENT, a, param=0, width=width)

    def component(self, a, index):
        return self.node(OP_COMPONENT, a, param=index, width=1)

    def combine(self, *values):
        return self.node(OP_COMBINE, *values, width=max(3, len(values)) if len(values) > 1 else 1)

    def dot(self, a, b):
        return self.component(self.node(OP_VECTOR_MATH, a, b, param=VECTOR_MATH["DOT_PRODUCT"], width=4), 3)

    def luminance(self, color):
        return self.dot(color, self.const(LUMINANCE))

    def normalize(self, a):
        if a.op in (OP_NORMAL_MAP, OP_BUMP) or (a.op == OP_VECTOR_MATH and a.param == VECTOR_MATH["NORMALIZE"]):
            return a        # unit already
        return self.node(OP_VECTOR_MATH, a, param=VECTOR_MATH["NORMALIZE"], width=3)


def _bounds(node, texture_bounds):
    """(low, high) over the components of a new node, from its arguments' (loose but safe)."""
    args = [arg for arg in node.args if arg is not None]
    low = [arg.low for arg in args]
    high = [arg.high for arg in args]
    op, param = node.op, node.param
    if op == OP_MATH:
        kind = tracer.scene.MATH_OPERATIONS[param & 0xff]
        result = (-np.inf, np.inf)
        with np.errstate(all="ignore"):
            if kind == "ADD":
                result = (low[0] + low[1], high[0] + high[1])
            elif kind == "SUBTRACT":
                result = (low[0] - high[1], high[0] - low[1])
            elif kind == "MULTIPLY":
                products = [x * y for x in (low[0], high[0]) for y in (low[1], high[1])]
                products = [0.0 if np.isnan(value) else value for value in products]
                result = (min(products), max(products))
            elif kind == "DIVIDE" and low[0] >= 0 and low[1] >= 0:
                result = (0.0, np.inf)
            elif kind == "MAXIMUM":
                result = (max(low[:2]), max(high[:2]))
            elif kind == "MINIMUM":
                result = (min(low[:2]), min(high[:2]))
            elif kind == "SELECT":
                result = (min(low[1:3]), max(high[1:3]))
            elif kind in ("SQRT", "ABSOLUTE", "EXPONENT"):
                result = (0.0, np.inf)
            elif kind == "CLAMP_MINMAX":
                result = (low[1], high[2])
        if param & 0x400:
            result = (max(result[0], 0.0), min(result[1], 1.0)) if result[0] <= 1 and result[1] >= 0 else (0.0, 1.0)
        return result
    if op in (OP_COMPONENT,):
        return low[0], high[0]
    if op == OP_COMBINE:
        return (min(low), max(high)) if len(args) == sum(1 for _ in node.args) else (min(low + [0.0]), max(high + [0.0]))
    if op == OP_MIX and (param & 0x10 or (args[2].low >= 0 and args[2].high <= 1)):
        return min(low[:2]), max(high[:2])
    if op == OP_MIX_COLOR:
        if param & 0x200:
            return 0.0, 1.0
        if param & 0xff == BLEND["MIX"] and (param & 0x100 or (args[0].low >= 0 and args[0].high <= 1)):
            return min(low[1:3]), max(high[1:3])
    if op == OP_IMAGE:
        return texture_bounds(node.data[1])
    if op == OP_RAMP:
        table = np.asarray(node.data[1])
        return float(table.min()), float(table.max())
    if op == OP_CHECKER:
        return min(low[1:3] + [0.0]), max(high[1:3] + [1.0])
    if op in (OP_HSV,):
        return 0.0, np.inf
    if op in (OP_NORMAL_MAP, OP_BUMP, OP_FRESNEL, OP_LAYER_WEIGHT) or (
            op == OP_INPUT and node.param & 0xff in (INPUT_NORMAL, INPUT_TRUE_NORMAL, INPUT_INCOMING)):
        return (0.0, 1.0) if op in (OP_FRESNEL, OP_LAYER_WEIGHT) else (-1.0, 1.0)
    if op == OP_INPUT and node.param & 0xff == INPUT_BACKFACING:
        return 0.0, 1.0
    return -np.inf, np.inf


# Math operations folded here in numpy, the VM's arithmetic repeated (float64, stored float32), so that a
# material of constants is folded without compiling the VM; all others go through programs.fold.
_SIMPLE = {tracer.scene.MATH[name]: function for name, function in (
    ("ADD", lambda a, b, c: a + b), ("SUBTRACT", lambda a, b, c: a - b), ("MULTIPLY", lambda a, b, c: a * b),
    ("DIVIDE", lambda a, b, c: np.divide(a, b, out=np.zeros_like(a), where=b != 0)),
    ("MAXIMUM", lambda a, b, c: np.maximum(a, b)), ("MINIMUM", lambda a, b, c: np.minimum(a, b)),
    ("SELECT", lambda a, b, c: np.where(a > 0, b, c)),
    ("CLAMP_MINMAX", lambda a, b, c: np.minimum(np.maximum(a, b), c)),
    ("SQRT", lambda a, b, c: np.sqrt(np.maximum(a, 0))))}


def _fold_simple(op, args, param):
    """A constant instruction's value (4,) float32 when it is simple arithmetic, else None."""
    values = [np.zeros(4) if arg is None else arg.value.astype(np.float64) for arg in args]
    if op == OP_COMPONENT:
        return np.full(4, values[0][param], np.float32)
    if op == OP_COMBINE:
        return np.array([value[0] for value in values], np.float32)
    if op != OP_MATH or _SIMPLE.get(param & 0xff) is None:
        return None
    width = ((param >> 8) & 3) + 1
    a, b, c = (np.full(4, value[0]) if param & flag else value for value, flag in zip(values[:3], (0x800, 0x1000, 0x2000)))
    with np.errstate(all="ignore"):
        result = _SIMPLE[param & 0xff](a, b, c)
    if param & 0x400:
        result = np.clip(result, 0.0, 1.0)
    out = np.zeros(4, np.float32)
    out[:width] = result[:width]
    return out


# -- estimates: a material row's constants for a programmed channel ------------------------------------

def estimate(expr, texture_means, memo=None):
    """A rough mean of expr (4,) float32 over a surface: textures at their mean colour, UVs and attributes
    at mid values, normals up. Per-material set-up (an emitter's power, lobe tables) uses it; hits never."""
    memo = {} if memo is None else memo
    stack = [expr]
    while stack:
        node = stack[-1]
        if id(node) in memo:
            stack.pop()
            continue
        pending = [arg for arg in node.args if arg is not None and id(arg) not in memo]
        if pending:
            stack.extend(pending)
            continue
        stack.pop()
        memo[id(node)] = _estimate_node(node, [None if arg is None else memo[id(arg)] for arg in node.args],
                                        texture_means)
    return memo[id(expr)]


def _estimate_node(node, args, texture_means):
    if node.op is None:
        return node.value
    if node.op == OP_IMAGE:
        return np.asarray(texture_means(node.data[1]), np.float32)
    if node.op in (OP_UV, OP_ATTRIBUTE):
        return np.array([0.5, 0.5, 0.5, 1.0], np.float32)
    if node.op == OP_INPUT:
        kind = node.param & 0xff
        if kind in (INPUT_NORMAL, INPUT_TRUE_NORMAL, INPUT_INCOMING, INPUT_OBJECT_NORMAL, INPUT_REFLECTION):
            return np.array([0, 0, 1, 0], np.float32)
        if kind == INPUT_GENERATED:
            return np.array([0.5, 0.5, 0.5, 0], np.float32)
        return np.zeros(4, np.float32)
    if node.op == OP_FRESNEL:
        eta = max(float(args[0][0]), 1e-5)
        return np.array([((eta - 1) / (eta + 1)) ** 2, 0, 0, 0], np.float32)
    if node.op == OP_LAYER_WEIGHT:
        return np.array([0.1, 0.3, 0, 0], np.float32)
    if node.op in (OP_NORMAL_MAP, OP_BUMP):
        return np.array([0, 0, 1, 0], np.float32)
    data = node.data
    constants = ramps = None
    param = node.param
    if data is not None and data[0] == "ramp":
        ramps, param = np.asarray(data[1], np.float32)[None], param & ~0xffffff
    elif data is not None and data[0] == "matrix":
        constants, param = np.asarray(data[1], np.float32).reshape(3, 4), param & ~0xffffff
    with np.errstate(all="ignore"):
        return np.nan_to_num(programs.fold(node.op, args, param, constants, ramps), posinf=0, neginf=0)


# -- emission: Exprs -> one program per material -------------------------------------------------------

def emit_program(builder, material, channels, resolve):
    """Emit the program of a material: channels {surface channel name: Expr} (non-constant ones); resolve
    (kind, name) -> index of a texture row / UV map / attribute / tangent set. Returns the Program."""
    program = builder.program(material)
    bits = programs.CHANNEL_BIT
    masks, order = {}, []
    for name, root in channels.items():
        # depth-first from each stored channel: every node it reaches carries the channel's bit
        stack, seen = [root], set()
        while stack:
            node = stack.pop()
            if id(node) in seen:
                continue
            seen.add(id(node))
            masks[id(node)] = masks.get(id(node), 0) | bits[name]
            stack.extend(arg for arg in node.args if arg is not None)
    # post-order over all roots: arguments before the nodes that read them
    placed, stack = set(), [(root, False) for root in reversed(list(channels.values()))]
    while stack:
        node, ready = stack.pop()
        if id(node) in placed:
            continue
        if ready:
            placed.add(id(node))
            order.append(node)
            continue
        stack.append((node, True))
        stack.extend((arg, False) for arg in reversed(node.args) if arg is not None and id(arg) not in placed)
    register, constant_rows = {}, {}
    for node in order:
        mask = masks[id(node)]
        if node.constant:
            key = node.value.tobytes()
            if key not in constant_rows:
                constant_rows[key] = builder.constant(node.value)
            register[id(node)] = program.emit(OP_CONST, param=constant_rows[key], mask=mask)
            continue
        param = node.param
        if node.data is not None:
            kind, value = node.data
            if kind == "ramp":
                param |= builder.ramp(value)
            elif kind == "matrix":
                rows = [builder.constant(row) for row in np.asarray(value, np.float32).reshape(3, 4)]
                param |= rows[0]
            elif kind == "tangent":
                param |= (resolve("tangent", value) + 1) << 4
            else:
                param |= resolve(kind, value)
        args = [-1 if arg is None else register[id(arg)] for arg in node.args]
        register[id(node)] = program.emit(node.op, *args, param=param, mask=mask)
    for name, root in channels.items():
        program.store(register[id(root)], name)
    return program


# -- nodes ---------------------------------------------------------------------------------------------

class NodeCompiler:
    """The Exprs of the sockets of one material's node tree.

    context: the material's _Context (graph, textures, unsupported(), where()). follow_link: materials'
    (reroutes, muted nodes and groups). A node we cannot read is reported once (context.unsupported)
    and the socket it feeds keeps its own value.
    """

    def __init__(self, context, follow_link):
        self.context, self.graph, self.follow_link = context, context.graph, follow_link
        self.offset, self.filter_width = BUMP_CENTER, None
        self._memo = {}
        self._active = set()

    # -- sockets -----------------------------------------------------------------------------------
    def float(self, socket, stack):
        return self.input(socket, stack, _FLOAT)

    def vector(self, socket, stack):
        return self.input(socket, stack, _VECTOR)

    def color(self, socket, stack):
        return self.input(socket, stack, _COLOR)

    def linked(self, socket, stack):
        """Whether anything feeds the input (through reroutes, muted nodes and groups)."""
        return socket is not None and self.follow_link(socket, stack).output is not None

    def input(self, socket, stack, kind):
        source = self.follow_link(socket, stack)
        if source.output is not None:
            value = self.output(source.output, source.stack, socket)
            if value is not None:
                return self.convert(value[0], value[1], kind)
        return self.default(source.socket, kind)

    def default(self, socket, kind):
        value = getattr(socket, "default_value", None)
        if value is None:
            return self.graph.const(0.0, 1 if kind == _FLOAT else 3)
        if isinstance(value, (int, float)):
            return self.convert(self.graph.const(float(value)), _FLOAT, kind)
        values = tuple(value)[:3]
        own = _COLOR if len(tuple(value)) == 4 else _VECTOR
        return self.convert(self.graph.const(values, 3), own, kind)

    def convert(self, value, have, want):
        """Blender's implicit socket conversions, as Cycles makes them."""
        g = self.graph
        if want == _FLOAT:
            if have == _FLOAT:
                return value
            if have == _COLOR:
                return g.luminance(value)
            return g.dot(value, g.const((1 / 3, 1 / 3, 1 / 3)))
        if have == _FLOAT:
            return g.splat(value, 3)
        return value

    def output(self, output, stack, fed):
        """(Expr, kind) of a node output, or None (reported) when the node cannot be read."""
        node = output.node
        key = (output.as_pointer(), tuple(group.as_pointer() for group in stack), self.offset)
        if key in self._memo:
            return self._memo[key]
        if key in self._active or len(self._active) > 400:
            self.context.unsupported(node.name, f"{_label(node)}: node tree too deep or cyclic")
            return None
        self._active.add(key)
        try:
            handler = getattr(self, "_" + node.type.lower(), None)
            result = None if handler is None else handler(node, output, stack)
        finally:
            self._active.discard(key)
        if result is None:
            if handler is not None:
                return None     # the handler has said what it cannot do
            self.context.unsupported(node.name, f"{_label(node)} on {fed.name} (using the socket's value)")
        self._memo[key] = result
        return result

    # -- hit inputs --------------------------------------------------------------------------------
    def _leaf(self, op, kind, data=None, reads=None, offset_ok=True):
        offset = self.offset if offset_ok else BUMP_CENTER
        return self.graph.leaf(op, kind, offset, self.filter_width, data=data, reads=reads)

    def uv(self, name=""):
        return self._leaf(OP_UV, 0, data=("uv", name), reads=("uv", name))

    def attribute(self, name):
        return self.graph.leaf(OP_ATTRIBUTE, 0, self.offset, self.filter_width, data=("attribute", name),
                               reads=("attribute", name), width=4)

    def hit_input(self, kind):
        offset_ok = kind in (INPUT_POSITION, INPUT_NORMAL, INPUT_GENERATED, INPUT_OBJECT)
        reads = {INPUT_GENERATED: ("generated",), INPUT_OBJECT: ("object",), INPUT_OBJECT_NORMAL: ("object",)}.get(kind)
        return self._leaf(OP_INPUT, kind, reads=reads, offset_ok=offset_ok)

    def coordinates(self, node, stack, default):
        """A texture node's Vector input: what feeds it, else its implicit coordinates (UV / Generated)."""
        socket = node.inputs.get("Vector")
        if self.linked(socket, stack):
            return self.vector(socket, stack)
        return self.uv() if default == "UV" else self.hit_input(INPUT_GENERATED)

    # -- input nodes -------------------------------------------------------------------------------
    def _value(self, node, output, stack):
        return self.graph.const(float(output.default_value)), _FLOAT

    def _rgb(self, node, output, stack):
        return self.graph.const(tuple(output.default_value)[:3], 3), _COLOR

    def _tex_coord(self, node, output, stack):
        name = output.identifier
        if name == "UV":
            return self.uv(), _VECTOR
        if name == "Generated":
            return self.hit_input(INPUT_GENERATED), _VECTOR
        if name == "Normal":
            return self.hit_input(INPUT_OBJECT_NORMAL), _VECTOR
        if name == "Reflection":
            return self.hit_input(INPUT_REFLECTION), _VECTOR
        if name == "Object":
            target = getattr(node, "object", None)
            if target is None:
                return self.hit_input(INPUT_OBJECT), _VECTOR
            inverse = np.linalg.inv(np.array(target.matrix_world, np.float64).reshape(4, 4))[:3]
            return self.graph.node(OP_AFFINE, self.hit_input(INPUT_POSITION), data=("matrix", inverse)), _VECTOR
        self.context.unsupported(f"{node.name}:{name}", f"{_label(node)} output {name} (using 0)")
        return None

    def _uvmap(self, node, output, stack):
        return self.uv(node.uv_map or ""), _VECTOR

    def _new_geometry(self, node, output, stack):
        kinds = {"Position": INPUT_POSITION, "Normal": INPUT_NORMAL, "True Normal": INPUT_TRUE_NORMAL,
                 "Incoming": INPUT_INCOMING, "Backfacing": INPUT_BACKFACING}
        kind = kinds.get(output.identifier)
        if kind is None:
            self.context.unsupported(f"{node.name}:{output.name}", f"{_label(node)} output {output.name} (using 0)")
            return None
        value = self.hit_input(kind)
        return (self.graph.component(value, 0), _FLOAT) if kind == INPUT_BACKFACING else (value, _VECTOR)

    def _attribute(self, node, output, stack):
        if getattr(node, "attribute_type", "GEOMETRY") != "GEOMETRY":
            self.context.unsupported(node.name, f"{_label(node)} of type {node.attribute_type} (using 0)")
            return None
        return self._attribute_output(self.attribute(node.attribute_name), output.identifier)

    def _vertex_color(self, node, output, stack):
        return self._attribute_output(self.attribute(node.layer_name or ""), output.identifier)

    def _attribute_output(self, value, name):
        g = self.graph
        if name == "Alpha":
            return g.component(value, 3), _FLOAT
        if name == "Fac":
            return g.dot(value, g.const((1 / 3, 1 / 3, 1 / 3))), _FLOAT
        return value, _VECTOR if name == "Vector" else _COLOR

    # -- textures ----------------------------------------------------------------------------------
    def _tex_image(self, node, output, stack):
        g = self.graph
        row, mean = self.context.textures.image_row(node, self.context.where(node))
        if row < 0:
            value = g.const((1.0, 0.0, 1.0, 1.0), 4)          # Blender's pink for images it cannot load
        else:
            # Cycles associates a colour image's alpha (Straight: premultiplies the texels before interpolating)
            # and divides it out again only where the Alpha output is used; data images stay as they are
            image = node.image
            mode = getattr(image, "alpha_mode", "STRAIGHT")
            associated = (not image.colorspace_settings.is_data and mode in ("STRAIGHT", "PREMUL")
                          and self.context.textures.has_alpha(row))
            alpha_used = node.outputs["Alpha"].is_linked
            premultiply = associated and mode == "STRAIGHT"
            flags = (int(premultiply) << 24 | int(associated and alpha_used) << 25
                     | int(premultiply and not image.is_float) << 26)
            value = g.node(OP_IMAGE, self.coordinates(node, stack, "UV"), width=4, param=flags, data=("texture", row))
            if mode == "NONE" and output.identifier == "Alpha":
                return g.const(1.0), _FLOAT
        if output.identifier == "Alpha":
            return g.component(value, 3), _FLOAT
        return value, _COLOR

    def _tex_checker(self, node, output, stack):
        g = self.graph
        value = g.node(OP_CHECKER, self.coordinates(node, stack, "GENERATED"), self.color(node.inputs["Color1"], stack),
                       self.color(node.inputs["Color2"], stack), self.float(node.inputs["Scale"], stack), width=4)
        if output.identifier == "Fac":
            return g.component(value, 3), _FLOAT
        return value, _COLOR

    # -- converters --------------------------------------------------------------------------------
    def _separate_color(self, node, output, stack):
        g = self.graph
        color = self.color(node.inputs["Color"], stack)
        mode = getattr(node, "mode", "RGB")
        if mode in ("HSV", "HSL"):
            color = g.node(OP_COLOR_SPACE, color, param=COLOR_SPACES.index("RGB_TO_" + mode))
        return g.component(color, ("Red", "Green", "Blue").index(output.identifier)), _FLOAT

    def _combine_color(self, node, output, stack):
        g = self.graph
        color = g.combine(*(self.float(node.inputs[name], stack) for name in ("Red", "Green", "Blue")))
        mode = getattr(node, "mode", "RGB")
        if mode in ("HSV", "HSL"):
            color = g.node(OP_COLOR_SPACE, color, param=COLOR_SPACES.index(mode + "_TO_RGB"))
        return color, _COLOR

    def _sepxyz(self, node, output, stack):
        return self.graph.component(self.vector(node.inputs["Vector"], stack), "XYZ".index(output.identifier)), _FLOAT

    def _combxyz(self, node, output, stack):
        return self.graph.combine(*(self.float(node.inputs[name], stack) for name in "XYZ")), _VECTOR

    def _math(self, node, output, stack):
        inputs = [self.float(socket, stack) for socket in list(node.inputs)[:3]]
        if node.operation not in tracer.scene.MATH:
            self.context.unsupported(node.name, f"{_label(node)} operation {node.operation} (using 0)")
            return None
        return self.graph.math(node.operation, *inputs, width=1, clamp=bool(node.use_clamp)), _FLOAT

    # Vector Math operations that are Math per component (Cycles' svm_vector_math computes them so)
    _PER_COMPONENT = {"ADD": "ADD", "SUBTRACT": "SUBTRACT", "MULTIPLY": "MULTIPLY", "DIVIDE": "DIVIDE",
                      "MULTIPLY_ADD": "MULTIPLY_ADD", "ABSOLUTE": "ABSOLUTE", "MINIMUM": "MINIMUM",
                      "MAXIMUM": "MAXIMUM", "FLOOR": "FLOOR", "CEIL": "CEIL", "FRACTION": "FRACT",
                      "MODULO": "MODULO", "WRAP": "WRAP", "SNAP": "SNAP", "SINE": "SINE", "COSINE": "COSINE",
                      "TANGENT": "TANGENT", "POWER": "POWER", "SIGN": "SIGN"}

    def _vect_math(self, node, output, stack):
        g = self.graph
        operation = node.operation
        vectors = [self.vector(socket, stack) for socket in list(node.inputs)[:3]]
        # the fourth input: Scale (REFRACT's IOR); found by position, its name varies with the operation
        scale = self.float(node.inputs[3], stack) if len(node.inputs) > 3 else g.const(1.0)
        if operation in self._PER_COMPONENT:
            value, is_vector = g.math(self._PER_COMPONENT[operation], *vectors, width=3), True
        elif operation == "SCALE":
            value, is_vector = g.math("MULTIPLY", vectors[0], scale, width=3), True
        elif operation in VECTOR_MATH:
            value = g.node(OP_VECTOR_MATH, vectors[0], vectors[1], vectors[2], scale, param=VECTOR_MATH[operation],
                           width=4)
            is_vector = operation not in ("DOT_PRODUCT", "DISTANCE", "LENGTH")
        else:
            self.context.unsupported(node.name, f"{_label(node)} operation {operation} (using 0)")
            return None
        if output.identifier == "Value":
            return (g.component(value, 3) if not is_vector else g.const(0.0)), _FLOAT
        return (value if is_vector else g.const(0.0, 3)), _VECTOR

    def _mix(self, node, output, stack):
        g = self.graph
        kind = node.data_type
        inputs = {socket.identifier: socket for socket in node.inputs}
        clamp = bool(node.clamp_factor)
        if kind == "FLOAT":
            factor = self.float(inputs["Factor_Float"], stack)
            a, b = self.float(inputs["A_Float"], stack), self.float(inputs["B_Float"], stack)
            return g.node(OP_MIX, a, b, factor, param=1 | clamp << 4, width=1), _FLOAT
        if kind == "VECTOR":
            uniform = node.factor_mode == "UNIFORM"
            factor = self.float(inputs["Factor_Float"], stack) if uniform else self.vector(inputs["Factor_Vector"], stack)
            a, b = self.vector(inputs["A_Vector"], stack), self.vector(inputs["B_Vector"], stack)
            return g.node(OP_MIX, a, b, factor, param=3 | clamp << 4 | (not uniform) << 5, width=3), _VECTOR
        if kind == "RGBA":
            factor = self.float(inputs["Factor_Float"], stack)
            a, b = self.color(inputs["A_Color"], stack), self.color(inputs["B_Color"], stack)
            return self._blend(node.blend_type, factor, a, b, clamp, bool(node.clamp_result)), _COLOR
        self.context.unsupported(node.name, f"{_label(node)} of type {kind} (using its value)")
        return None

    def _mix_rgb(self, node, output, stack):
        # the legacy node always clamps its factor (Cycles' svm_mix_clamped_factor)
        return self._blend(node.blend_type, self.float(node.inputs["Fac"], stack),
                           self.color(node.inputs["Color1"], stack), self.color(node.inputs["Color2"], stack),
                           True, bool(node.use_clamp)), _COLOR

    def _blend(self, blend_type, factor, a, b, clamp_factor, clamp_result):
        return self.graph.node(OP_MIX_COLOR, factor, a, b, param=BLEND[blend_type] | clamp_factor << 8
                               | clamp_result << 9, width=3)

    def _valtorgb(self, node, output, stack):
        g = self.graph
        ramp = node.color_ramp
        table = np.array([ramp.evaluate(i / (RAMP_SIZE - 1)) for i in range(RAMP_SIZE)], np.float32)
        interpolate = ramp.interpolation != "CONSTANT"
        value = g.node(OP_RAMP, self.float(node.inputs["Fac"], stack), param=int(interpolate) << 24, width=4,
                       data=("ramp", table))
        if output.identifier == "Alpha":
            return g.component(value, 3), _FLOAT
        return value, _COLOR

    def _invert(self, node, output, stack):
        g = self.graph
        color = self.color(node.inputs["Color"], stack)
        return g.node(OP_MIX, color, g.sub(g.const(1.0, 3), color), self.float(node.inputs["Fac"], stack), param=3,
                      width=3), _COLOR

    def _gamma(self, node, output, stack):
        g = self.graph
        return g.math("GAMMA", self.color(node.inputs["Color"], stack), self.float(node.inputs["Gamma"], stack),
                      width=3), _COLOR

    def _brightcontrast(self, node, output, stack):
        g = self.graph
        bright, contrast = self.float(node.inputs["Bright"], stack), self.float(node.inputs["Contrast"], stack)
        a = g.add(g.const(1.0), contrast)
        b = g.sub(bright, g.mul(contrast, g.const(0.5)))
        scaled = g.math("MULTIPLY_ADD", self.color(node.inputs["Color"], stack), a, b, width=3)
        return g.maximum(scaled, g.const(0.0, 3)), _COLOR

    def _hue_sat(self, node, output, stack):
        g = self.graph
        hsv = g.combine(*(self.float(node.inputs[name], stack) for name in ("Hue", "Saturation", "Value")))
        return g.node(OP_HSV, self.color(node.inputs["Color"], stack), hsv, self.float(node.inputs["Fac"], stack),
                      width=3), _COLOR

    def _rgbtobw(self, node, output, stack):
        return self.graph.luminance(self.color(node.inputs["Color"], stack)), _FLOAT

    def _clamp(self, node, output, stack):
        operation = "CLAMP_RANGE" if node.clamp_type == "RANGE" else "CLAMP_MINMAX"
        return self.graph.math(operation, *(self.float(node.inputs[name], stack) for name in ("Value", "Min", "Max")),
                               width=1), _FLOAT

    _MAP_RANGE = {"LINEAR": MAP_RANGE_LINEAR, "STEPPED": MAP_RANGE_STEPPED, "SMOOTHSTEP": MAP_RANGE_SMOOTHSTEP,
                  "SMOOTHERSTEP": MAP_RANGE_SMOOTHERSTEP}

    def _map_range(self, node, output, stack):
        g = self.graph
        inputs = {socket.identifier: socket for socket in node.inputs}
        param = self._MAP_RANGE[node.interpolation_type] | bool(node.clamp) << 4
        if node.data_type == "FLOAT":
            bounds = g.combine(*(self.float(inputs[name], stack) for name in ("From Min", "From Max", "To Min", "To Max")))
            return g.node(OP_MAP_RANGE, self.float(inputs["Value"], stack), bounds, self.float(inputs["Steps"], stack),
                          param=param, width=1), _FLOAT
        vectors = [self.vector(inputs[name], stack) for name in
                   ("Vector", "From_Min_FLOAT3", "From_Max_FLOAT3", "To_Min_FLOAT3", "To_Max_FLOAT3", "Steps_FLOAT3")]
        parts = []
        for k in range(3):      # the vector node's rules, one component at a time
            value, *bounds, steps = (g.component(vector, k) for vector in vectors)
            parts.append(g.node(OP_MAP_RANGE, value, g.combine(*bounds), steps, param=param | 1 << 5, width=1))
        return g.combine(*parts), _VECTOR

    _MAPPING = {"POINT": MAPPING_POINT, "TEXTURE": MAPPING_TEXTURE, "VECTOR": MAPPING_VECTOR, "NORMAL": MAPPING_NORMAL}

    def _mapping(self, node, output, stack):
        g = self.graph
        kind = self._MAPPING.get(node.vector_type)
        vector = self.vector(node.inputs["Vector"], stack)
        parts = []
        for name, default in (("Location", 0.0), ("Rotation", 0.0), ("Scale", 1.0)):
            socket = node.inputs.get(name)
            parts.append(g.const(default, 3) if socket is None or not socket.enabled else self.vector(socket, stack))
        location, rotation, scale = parts
        if kind != MAPPING_NORMAL and all(part.constant for part in parts) and np.all(scale.value[:3] != 0):
            return g.node(OP_AFFINE, vector, data=("matrix", _mapping_affine(kind, *(p.value[:3] for p in parts))),
                          width=3), _VECTOR
        return g.node(OP_MAPPING, vector, location, rotation, scale, param=kind, width=3), _VECTOR

    def _fresnel(self, node, output, stack):
        normal = node.inputs.get("Normal")
        normal = self.vector(normal, stack) if self.linked(normal, stack) else None
        return self.graph.node(OP_FRESNEL, self.float(node.inputs["IOR"], stack), normal, width=1), _FLOAT

    def _layer_weight(self, node, output, stack):
        g = self.graph
        normal = node.inputs.get("Normal")
        normal = self.vector(normal, stack) if self.linked(normal, stack) else None
        value = g.node(OP_LAYER_WEIGHT, self.float(node.inputs["Blend"], stack), normal, width=3)
        return g.component(value, 0 if output.identifier == "Fresnel" else 1), _FLOAT

    # -- normals -----------------------------------------------------------------------------------
    _SPACES = {"TANGENT": NORMAL_MAP_TANGENT, "OBJECT": NORMAL_MAP_OBJECT, "WORLD": NORMAL_MAP_WORLD,
               "BLENDER_OBJECT": NORMAL_MAP_BLENDER_OBJECT, "BLENDER_WORLD": NORMAL_MAP_BLENDER_WORLD}

    def _normal_map(self, node, output, stack):
        g = self.graph
        space = self._SPACES[node.space]
        color = self.color(node.inputs["Color"], stack)
        strength = self.float(node.inputs["Strength"], stack)
        data = None
        if space == NORMAL_MAP_TANGENT:
            name = node.uv_map or ""
            g.reads.update({("tangent", name), ("uv", name)})
            data = ("tangent", name)
        elif space in (NORMAL_MAP_OBJECT, NORMAL_MAP_BLENDER_OBJECT):
            g.reads.add(("object",))
        return g.node(OP_NORMAL_MAP, color, strength, param=space, width=3, data=data), _VECTOR

    def _bump(self, node, output, stack):
        g = self.graph
        inputs = node.inputs
        normal = inputs.get("Normal")
        normal = self.vector(normal, stack) if self.linked(normal, stack) else None
        strength, distance = self.float(inputs["Strength"], stack), self.float(inputs["Distance"], stack)
        # Blender 4.2's Bump offsets by the whole differential (filter width 1); 4.3+ has the input
        width = self.float(inputs["Filter Width"], stack) if "Filter Width" in inputs else g.const(1.0)
        if not width.constant:
            self.context.unsupported(f"{node.name}:Filter Width", f"{_label(node)} Filter Width from a node "
                                                                  "(using its value)")
            width = g.const(float(inputs["Filter Width"].default_value))
        heights = []
        saved = self.offset, self.filter_width
        try:
            for offset in (BUMP_CENTER, BUMP_DX, BUMP_DY):
                self.offset, self.filter_width = offset, width
                heights.append(self.float(inputs["Height"], stack))
        finally:
            self.offset, self.filter_width = saved
        if all(height.constant for height in heights):      # a flat height bumps nothing
            return (normal if normal is not None else self.hit_input(INPUT_NORMAL)), _VECTOR
        return g.node(OP_BUMP, g.combine(*heights), g.combine(strength, distance, width), normal,
                      param=int(bool(node.invert)), width=3), _VECTOR

    # -- reroute-like nodes follow_link does not see (none) -----------------------------------------


def euler_xyz(rotation):
    """The (3, 3) rotation of Blender's Euler XYZ angles (radians): X first, then Y, then Z."""
    cx, cy, cz = np.cos(rotation)
    sx, sy, sz = np.sin(rotation)
    rot_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rot_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rot_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rot_z @ rot_y @ rot_x


def _mapping_affine(kind, location, rotation, scale):
    """A constant Mapping node as a (3, 4) affine map (Blender's Euler XYZ rotation)."""
    rotate = euler_xyz(rotation)
    affine = np.zeros((3, 4))
    if kind == MAPPING_POINT:
        affine[:, :3], affine[:, 3] = rotate @ np.diag(scale), location
    elif kind == MAPPING_TEXTURE:
        inverse = np.diag(1.0 / np.asarray(scale, np.float64)) @ rotate.T
        affine[:, :3], affine[:, 3] = inverse, -inverse @ location
    else:
        affine[:, :3] = rotate @ np.diag(scale)
    return affine


def _label(node):
    return f"'{node.name}' ({node.bl_label})"
