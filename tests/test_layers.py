"""The layering of ``docs/architecture.md``, checked on the source: imports point down only, no two
modules import each other (directly or round a loop), and the constants of :mod:`dyn3d.spec` have
no second home.

The tests read every ``.py`` under ``dyn3d/`` with :mod:`ast` and import nothing, so they fail the
same way whatever is installed. Each failure message lists every violation, not just the first.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

from dyn3d import spec

PKG = Path(__file__).resolve().parents[1] / "dyn3d"

#: Module prefix -> layer. A module may import its own layer and any lower one. ``dyn3d`` itself
#: (the package ``__init__``, kept tiny) sits at the bottom with the spec. The apps are ordered too:
#: the experiments draw with plots, the demo runs experiments, the command line runs the demo.
LAYERS: dict[str, int] = {
    "dyn3d": 0,
    "dyn3d.spec": 0,
    "dyn3d.io": 1,
    "dyn3d.geometry": 2,
    "dyn3d.render": 2,
    "dyn3d.scenes": 3,
    "dyn3d.bench": 4,
    "dyn3d.models": 5,
    "dyn3d.eval": 6,
    "dyn3d.rl": 7,
    "dyn3d.plots": 8,
    "dyn3d.experiments": 9,
    "dyn3d.demo": 10,
    "dyn3d.cli": 11,
    "dyn3d.__main__": 11,
}
LAYER_NAMES = {0: "spec", 1: "io", 2: "geometry/render", 3: "scenes", 4: "bench", 5: "models",
               6: "eval", 7: "rl", 8: "plots", 9: "experiments", 10: "demo", 11: "cli"}
#: Same-layer edges that are still forbidden: the rasterizer may use geometry, never the reverse.
FORBIDDEN: set[tuple[str, str]] = {("dyn3d.geometry", "dyn3d.render")}
#: TEMPORARY (issue 21): upward imports still in the tree, (importing module, imported module).
#: Each is removed with its fix; a listed edge that is gone fails the test, so the list cannot go stale.
#: - the training ablation builds its rooms through ``dyn3d.cli.main`` (cli → demo → experiments →
#:   cli); the lead replaces it by ``dyn3d.bench.build.build`` and removes this entry.
ALLOWED_FOR_NOW: set[tuple[str, str]] = set()


def _modules() -> dict[str, Path]:
    """Dotted name -> file of every module under dyn3d/."""
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _parse(path: Path) -> ast.Module:
    """The file's AST; a file that does not parse is itself reported, as one violation line."""
    try:
        return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    except FileNotFoundError:  # removed since the test listed the package: nothing to check
        return ast.Module(body=[], type_ignores=[])
    except SyntaxError as err:
        raise _Unparsable(f"{path.relative_to(PKG.parent)}:{err.lineno}: does not parse: {err.msg}") from err


class _Unparsable(Exception):
    pass


def _owner(name: str) -> str | None:
    """The layer-table key that ``name`` belongs to (longest prefix; ``dyn3d`` only exactly)."""
    if name == "dyn3d":
        return "dyn3d"
    best = None
    for key in LAYERS:
        if key != "dyn3d" and (name == key or name.startswith(key + ".")):
            if best is None or len(key) > len(best):
                best = key
    return best


def _resolve_from(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _is_import_module(node: ast.AST) -> bool:
    return isinstance(node, ast.Call) and bool(node.args) and (
        (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
        or (isinstance(node.func, ast.Name) and node.func.id in ("import_module", "__import__")))


def _imports(module: str, path: Path, modules: dict[str, Path] | None = None) -> Iterator[tuple[int, str]]:
    """(line, imported dyn3d module) for every import in the file, lazy ones included.

    ``from A import b`` counts as importing ``A.b`` when that is a module (of ``modules``, default
    the package's), else ``A``. ``if TYPE_CHECKING:`` imports count: a type is a dependency too.
    String imports count: ``importlib.import_module("dyn3d.…")``; the values of a module-level dict
    in a module with a ``__getattr__`` (a lazy-attribute table); and, in a module that calls
    ``import_module`` on a variable, the ``dyn3d.…`` strings of its module-level lists and tuples (a
    registry such as the CLI's command modules).
    """
    modules = MODULES if modules is None else modules
    tree = _parse(path)
    is_package = path.name == "__init__.py"
    dynamic = False
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = _resolve_from(module, is_package, node)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield node.lineno, sub if sub in modules else base
        elif _is_import_module(node):
            arg = node.args[0]  # type: ignore[attr-defined]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                yield node.lineno, arg.value
            else:
                dynamic = True
    has_getattr = any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body)
    for stmt in tree.body:
        if not isinstance(stmt, ast.Assign | ast.AnnAssign):
            continue
        if has_getattr and isinstance(stmt.value, ast.Dict):
            for v in stmt.value.values:
                if isinstance(v, ast.Constant) and isinstance(v.value, str):
                    yield v.lineno, v.value
        elif dynamic and isinstance(stmt.value, ast.List | ast.Tuple):
            for v in stmt.value.elts:
                if isinstance(v, ast.Constant) and isinstance(v.value, str) and v.value.startswith("dyn3d."):
                    yield v.lineno, v.value


def _layer_violations(module: str, path: Path) -> list[str]:
    """One line per import of ``module`` (file ``path``) that breaks the layering."""
    src_key = _owner(module)
    rel = path.relative_to(PKG.parent) if path.is_relative_to(PKG.parent) else path
    if src_key is None:
        return [f"{rel}: module {module} is not in the layer table of tests/test_layers.py"]
    try:
        found = list(dict.fromkeys(_imports(module, path)))  # one line per (line, target)
    except _Unparsable as err:
        return [str(err)]
    out = []
    src = f"{module} [L{LAYERS[src_key]} {LAYER_NAMES[LAYERS[src_key]]}]"
    for line, target in found:
        if target != "dyn3d" and not target.startswith("dyn3d."):
            continue
        dst_key = _owner(target)
        where = f"{rel}:{line}: {src}"
        if dst_key is None:
            out.append(f"{where} imports {target}, which is not in the layer table")
        elif target not in MODULES:
            out.append(f"{where} imports {target}, which does not exist (moved?)")
        elif LAYERS[dst_key] > LAYERS[src_key] and (module, dst_key) not in ALLOWED_FOR_NOW:
            out.append(f"{where} imports {target} [L{LAYERS[dst_key]} "
                       f"{LAYER_NAMES[LAYERS[dst_key]]}]: upward")
        elif (src_key, dst_key) in FORBIDDEN:
            out.append(f"{where} imports {target}: {src_key} must not import {dst_key}")
    return out


def test_imports_point_down_only():
    violations = [v for module, path in MODULES.items() for v in _layer_violations(module, path)]
    for module, key in sorted(ALLOWED_FOR_NOW):  # an allowance outlives its edge: remove it
        if module not in MODULES or not any(_owner(t) == key for _, t in _imports(module, MODULES[module])):
            violations.append(f"ALLOWED_FOR_NOW lists {module} -> {key}, which is gone: remove the entry")
    assert not violations, f"{len(violations)} import(s) against the layering:\n" + "\n".join(violations)


# ------------------------------------------------------------------------------ import cycles
#: TEMPORARY (issue 21): import cycles still in the tree, each as the set of modules on its loop. A
#: group of modules that import each other passes only when it is made of listed loops; a listed
#: loop that is no longer inside such a group fails the test, so each entry goes with its fix.
KNOWN_CYCLES: list[frozenset[str]] = [
]


def _import_graph(modules: dict[str, Path]) -> dict[str, dict[str, int]]:
    """module -> {imported module: first line}, every import of :func:`_imports` between the files of
    ``modules`` (a package ``__init__`` is a node too: the CLI reaches its commands through it)."""
    graph: dict[str, dict[str, int]] = {}
    for module, path in modules.items():
        edges = graph.setdefault(module, {})
        for line, target in _imports(module, path, modules):
            if target in modules and target != module:
                edges.setdefault(target, line)
    return graph


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def _loop(graph: dict[str, dict[str, int]], comp: list[str], modules: dict[str, Path]) -> str:
    """One import loop through ``comp[0]``, as ``file:line`` steps (shortest, breadth first)."""
    inside = set(comp)
    start = comp[0]
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier and start not in prev:
        nxt = []
        for v in frontier:
            for w in graph[v]:
                if w in inside and w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    path = [start]
    while len(path) == 1 or path[-1] != start:
        path.append(prev[path[-1]])
    path.reverse()
    def rel(p: Path) -> Path:
        return p.relative_to(PKG.parent) if p.is_relative_to(PKG.parent) else p

    return " -> ".join(f"{rel(modules[a])}:{graph[a][b]}" for a, b in zip(path, path[1:], strict=False)) + f" -> {start}"


def _cycle_violations(modules: dict[str, Path], known: list[frozenset[str]]) -> list[str]:
    """One line per group of modules that import each other and is not made of ``known`` loops,
    and one per ``known`` loop that is in no such group."""
    graph = _import_graph(modules)
    found = [set(c) for c in _cycles(graph)]
    out = []
    for comp in found:
        covered = set().union(*(k for k in known if k <= comp))
        if comp - covered:
            c = sorted(comp)
            out.append(f"import cycle {' <-> '.join(c)}: {_loop(graph, c, modules)}")
    out += [f"KNOWN_CYCLES lists {sorted(k)}, which is no longer a cycle: remove the entry"
            for k in known if not any(k <= comp for comp in found)]
    return out


def test_no_import_cycles():
    # lazy and TYPE_CHECKING imports count: a cycle through them still ties the two files together
    violations = _cycle_violations(MODULES, KNOWN_CYCLES)
    assert not violations, f"{len(violations)} import cycle problem(s):\n" + "\n".join(violations)


def test_the_cycle_check_sees_lazy_and_type_only_cycles(tmp_path):
    # the cycles issue 21 found in scenes/synthetic, rebuilt: kinds imports layout at the top, layout
    # imports kinds inside a function, textures imports layout for a type only
    pkg = tmp_path / "dyn3d" / "scenes" / "synthetic"
    pkg.mkdir(parents=True)
    files = {
        "layout": "from dyn3d.scenes.synthetic.textures import Plane\n"
                  "def build_room():\n    from dyn3d.scenes.synthetic.kinds import build_walk_scene\n",
        "kinds": "from dyn3d.scenes.synthetic.layout import _place_objects\n",
        "textures": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                    "    from dyn3d.scenes.synthetic.layout import RoomObject\n",
        "mesh": "from . import textures\n",
    }
    modules = {}
    for name, text in files.items():
        (pkg / f"{name}.py").write_text(text)
        modules[f"dyn3d.scenes.synthetic.{name}"] = pkg / f"{name}.py"
    got = _cycle_violations(modules, [])
    assert len(got) == 1, got
    assert got[0].startswith("import cycle dyn3d.scenes.synthetic.kinds <-> dyn3d.scenes.synthetic.layout <-> "
                             "dyn3d.scenes.synthetic.textures: "), got
    assert "kinds.py:1 -> " in got[0] and "layout.py:" in got[0]
    # a known cycle passes, and one that is gone is reported so that its entry is removed
    cyc = frozenset(f"dyn3d.scenes.synthetic.{n}" for n in ("kinds", "layout", "textures"))
    assert _cycle_violations(modules, [cyc]) == []
    stale = frozenset({"dyn3d.scenes.synthetic.mesh", "dyn3d.scenes.synthetic.textures"})
    assert "no longer a cycle" in _cycle_violations(modules, [cyc, stale])[0]


def test_the_import_check_reads_a_command_registry(tmp_path):
    # the CLI imports its commands by name from a list: cli -> cli.demo is an import
    src = tmp_path / "__init__.py"
    src.write_text("import importlib\nCOMMANDS = ['dyn3d.cli.demo', 'not.dyn3d']\n"
                   "def main():\n    for name in COMMANDS:\n        importlib.import_module(name)\n")
    assert [x for x in _imports("dyn3d.cli", src) if x[1].startswith("dyn3d")] == [(2, "dyn3d.cli.demo")]


# ------------------------------------------------------------------------------ spec copies
def _spec_values() -> tuple[list[tuple[str, tuple[float, ...]]], list[tuple[str, frozenset[str]]],
                            dict[str, object]]:
    """Number tuples, string tuples and everything else (name -> value) that spec exports."""
    numbers, strings, other = [], [], {}
    for name in spec.__all__:
        v = getattr(spec, name)
        if callable(v):
            continue
        if isinstance(v, tuple) and len(v) >= 2 and all(_is_number(x) for x in v):
            numbers.append((name, tuple(sorted(float(x) for x in v))))
        elif isinstance(v, tuple) and len(v) >= 3 and all(isinstance(x, str) for x in v):
            strings.append((name, frozenset(v)))
        other[name] = v
    return numbers, strings, other


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _literal(node: ast.AST) -> object:
    try:
        return ast.literal_eval(node)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return None


#: Defaults that are a spec constant: a parameter, a config field or a CLI flag of one of these
#: names whose default literal equals the constant is a second home of it.
NAMED_DEFAULTS: dict[str, tuple[str, ...]] = {
    "fps": ("VIDEO_FPS",), "k": ("NUM_KEYFRAMES",), "alpha": ("SE3FPS_ALPHA",),
    "max_pixels": ("MAX_PIXELS", "RL_MAX_PIXELS"),
    "answer_weight": ("ANSWER_REWARD_WEIGHT",), "format_weight": ("FORMAT_REWARD_WEIGHT",),
    "kinematic_weight": ("KINEMATIC_REWARD_WEIGHT",),
}
#: (module, name) whose default only looks like the constant: another quantity of the same value.
NAMED_DEFAULT_LOOKALIKES: set[tuple[str, str]] = {
    ("dyn3d.geometry.sampling.flow", "alpha"),  # the flow proxy's magnitude weight, not SE(3)-FPS's α
}


def _default_literal(node: ast.AST | None) -> object:
    """The literal a default is: ``x = 8``, or the first argument / ``default=`` of a field helper
    (``_f(8, "help")``, ``field(default=8)``); None when it is not a plain number."""
    if isinstance(node, ast.Call):
        kw = [k.value for k in node.keywords if k.arg == "default"]
        node = kw[0] if kw else node.args[0] if node.args else None
    v = _literal(node) if node is not None else None
    return v if _is_number(v) else None


def _named_defaults(tree: ast.Module) -> Iterator[tuple[int, str, object]]:
    """(line, name, default) of every parameter, class field and ``add_argument`` flag named in
    :data:`NAMED_DEFAULTS` that has a literal number as its default."""
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            a = node.args
            pos = a.posonlyargs + a.args
            pairs = list(zip(pos[len(pos) - len(a.defaults):], a.defaults, strict=True))
            pairs += [(x, d) for x, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d is not None]
            for arg, d in pairs:
                if arg.arg in NAMED_DEFAULTS and (v := _default_literal(d)) is not None:
                    yield d.lineno, arg.arg, v
        elif isinstance(node, ast.ClassDef):
            for stmt in node.body:
                if (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)
                        and stmt.target.id in NAMED_DEFAULTS and (v := _default_literal(stmt.value)) is not None):
                    yield stmt.lineno, stmt.target.id, v
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "add_argument"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            name = node.args[0].value.lstrip("-").replace("-", "_")
            if name in NAMED_DEFAULTS and (v := _default_literal(node)) is not None:
                yield node.lineno, name, v


def _copies(path: Path, module: str = "") -> Iterator[tuple[int, str]]:
    numbers, strings, values = _spec_values()
    edges = spec.DELTA_D_EDGES
    # Δd edges, exact or rounded to 2-6 decimals, as a sequence; the first edge alone (√0.05 is
    # nothing else's number) exact or rounded to 4-6 decimals; SH_C0 exact or rounded to ≥ 6.
    edge_rows = {tuple(round(e, k) for e in edges) for k in range(2, 7)} | {tuple(edges)}
    single = {round(edges[0], k): "DELTA_D_EDGES" for k in (4, 5, 6)}
    single |= {e: "DELTA_D_EDGES" for e in edges}
    single |= {round(spec.SH_C0, k): "SH_C0" for k in range(6, 18)}
    single |= {float(spec.MAX_PIXELS): "MAX_PIXELS", float(spec.RL_MAX_PIXELS): "RL_MAX_PIXELS"}
    letters = {spec.ANSWER_LETTERS: "ANSWER_LETTERS", spec.OPTION_LETTERS: "OPTION_LETTERS"}
    tree = _parse(path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, str) and v in letters:
                yield node.lineno, f"the literal {v!r} (use dyn3d.spec.{letters[v]})"
            elif _is_number(v) and float(v) in single:
                yield node.lineno, f"the literal {v!r} (use dyn3d.spec.{single[float(v)]})"
        elif isinstance(node, ast.Tuple | ast.List | ast.Set):
            v = _literal(node)
            if v is None or not v:
                continue
            items = list(v)
            if len(items) >= 2 and all(_is_number(x) for x in items):
                key = tuple(sorted(float(x) for x in items))
                for name, spec_key in numbers:
                    if key == spec_key:
                        yield node.lineno, f"the literal {tuple(items)} (use dyn3d.spec.{name})"
                        break
                else:
                    if tuple(float(x) for x in items) in edge_rows:
                        yield node.lineno, f"the literal {tuple(items)} (use dyn3d.spec.DELTA_D_EDGES)"
            elif len(items) >= 3 and all(isinstance(x, str) for x in items):
                for name, spec_key in strings:
                    if frozenset(items) == spec_key:
                        yield node.lineno, f"the literal {tuple(items)} (use dyn3d.spec.{name})"
                        break
        elif isinstance(node, ast.Dict):
            v = _literal(node)
            for name, spec_v in values.items():
                if isinstance(spec_v, dict) and v == spec_v:
                    yield node.lineno, f"a literal copy of dyn3d.spec.{name}"
    for line, name, v in _named_defaults(tree):
        hits = [c for c in NAMED_DEFAULTS[name] if float(v) == float(getattr(spec, c))]  # type: ignore[arg-type]
        if hits and (module, name) not in NAMED_DEFAULT_LOOKALIKES:
            yield line, f"the default {name} = {v!r} (use dyn3d.spec.{hits[0]})"
    # a module-level constant named as in spec, bound to a literal: a second home of that constant
    for stmt in tree.body:
        targets = (stmt.targets if isinstance(stmt, ast.Assign)
                   else [stmt.target] if isinstance(stmt, ast.AnnAssign) and stmt.value else [])
        for t in targets:
            if isinstance(t, ast.Name) and t.id in values and _literal(stmt.value) is not None:
                yield stmt.lineno, f"{t.id} = <literal> (import it from dyn3d.spec)"


def test_spec_constants_have_one_home():
    violations = []
    for module, path in MODULES.items():
        if module == "dyn3d.spec":
            continue
        try:
            found = list(dict.fromkeys(_copies(path, module)))
        except _Unparsable as err:
            violations.append(str(err))
            continue
        violations += [f"{path.relative_to(PKG.parent)}:{line}: {what}" for line, what in found]
    assert not violations, (f"{len(violations)} copy(ies) of dyn3d.spec constants:\n"
                            + "\n".join(violations))


def test_the_copy_check_sees_copies(tmp_path):
    # the check itself: it flags each kind of copy and leaves look-alikes alone
    src = tmp_path / "m.py"
    src.write_text(
        "from dyn3d.spec import ROTATION_ANGLE_BINS\n"
        "EDGES = (0.2236, 0.7071, 1.4142, 3.1623)\n"
        "B = [0.1, 0.5, 1, 2, 5]\n"
        "L = 'ABCD'[0]\n"
        "MIN_ROTATION_DEG = 15.0\n"
        "OK = (0.5, 1.5, 3.5)\n"
        "S = {'fast', 'smooth', 'slow'}\n"
        "H = math.sqrt(0.5)\n"
    )
    found = [line for line, _ in _copies(src)]
    assert sorted(set(found)) == [2, 3, 4, 5, 7], list(_copies(src))


def test_the_copy_check_sees_spec_defaults(tmp_path):
    # a parameter, a config field or a CLI flag named for a spec constant, with its value as a literal
    src = tmp_path / "m.py"
    src.write_text(
        "def f(c2w, k=8, *, fps=30.0, alpha=0.5):\n"
        "    plot(alpha=0.7, fps=30)\n"
        "class C:\n"
        "    kinematic_weight: float = _f(0.1, 'weight')\n"
        "    max_pixels: int | None = field(default=100_352)\n"
        "    fps: float = 24.0\n"
        "p.add_argument('--alpha', type=float, default=0.7)\n"
        "p.add_argument('--k', type=int, default=None)\n"
        "BUDGET = 200_704\n"
    )
    got = list(_copies(src))
    assert sorted({line for line, _ in got}) == [1, 4, 5, 7, 9], got
    assert "the default fps = 30.0 (use dyn3d.spec.VIDEO_FPS)" in [w for _, w in got]
    assert "the default max_pixels = 100352 (use dyn3d.spec.RL_MAX_PIXELS)" in [w for _, w in got]
    # the flow proxy's α is another quantity that happens to be 0.7
    src.write_text("class FlowFPSConfig:\n    alpha: float = 0.7\n")
    assert list(_copies(src, "dyn3d.geometry.sampling.flow")) == []
    assert [line for line, _ in _copies(src, "dyn3d.geometry.sampling.se3fps")] == [2]


def test_the_import_check_resolves_relative_and_lazy_imports(tmp_path):
    pkg = tmp_path / "geometry"
    pkg.mkdir()
    src = pkg / "x.py"
    src.write_text(
        "from ..render import rasterization\n"
        "def f():\n"
        "    import dyn3d.rl.rewards\n"
        "    from dyn3d import spec\n"
        "    importlib.import_module('dyn3d.eval')\n"
    )
    got = sorted(_imports("dyn3d.geometry.x", src))
    assert got == [(1, "dyn3d.render"), (3, "dyn3d.rl.rewards"), (4, "dyn3d.spec"), (5, "dyn3d.eval")]


def test_the_import_check_flags_upward_and_forbidden_imports(tmp_path):
    src = tmp_path / "x.py"
    src.write_text(
        "from dyn3d.spec import SH_C0\n"
        "from dyn3d.render import rasterization\n"
        "def f():\n"
        "    from dyn3d.rl import rewards\n"
        "    import dyn3d.no_such_module\n"
    )
    got = _layer_violations("dyn3d.geometry.x", src)
    assert len(got) == 3, got
    assert "must not import dyn3d.render" in got[0] and "upward" in got[1]
    assert "not in the layer table" in got[2]
    assert _layer_violations("dyn3d.cli.x", src) == [got[2].replace(
        "dyn3d.geometry.x [L2 geometry/render]", "dyn3d.cli.x [L11 cli]")]


def test_the_apps_are_layered(tmp_path):
    # the cycle cli -> demo -> experiments -> cli: its last edge points up
    src = tmp_path / "x.py"
    src.write_text("from dyn3d.plots import plot_bars\ndef f():\n    from dyn3d.cli import main\n"
                   "    from dyn3d.demo import run_demo\n")
    got = _layer_violations("dyn3d.experiments.x", src)
    assert len(got) == 2 and all("upward" in v for v in got), got
    assert "dyn3d.cli [L11 cli]" in got[0] and "dyn3d.demo [L10 demo]" in got[1]
    assert _layer_violations("dyn3d.plots", src)[0].endswith("upward")
