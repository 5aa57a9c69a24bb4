"""The layering of ``docs/architecture.md``, checked on the source: imports point down only, and the
constants of :mod:`dyn3d.spec` have no second home.

Both tests read every ``.py`` under ``dyn3d/`` with :mod:`ast` and import nothing, so they fail the
same way whatever is installed. Each failure message lists every violation, not just the first.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

from dyn3d import spec

PKG = Path(__file__).resolve().parents[1] / "dyn3d"

#: Module prefix -> layer. A module may import its own layer and any lower one. ``dyn3d`` itself
#: (the package ``__init__``, kept tiny) sits at the bottom with the spec.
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
    "dyn3d.cli": 8,
    "dyn3d.experiments": 8,
    "dyn3d.demo": 8,
    "dyn3d.plots": 8,
    "dyn3d.__main__": 8,
}
LAYER_NAMES = {0: "spec", 1: "io", 2: "geometry/render", 3: "scenes", 4: "bench", 5: "models",
               6: "eval", 7: "rl", 8: "apps"}
#: Same-layer edges that are still forbidden: the rasterizer may use geometry, never the reverse.
FORBIDDEN: set[tuple[str, str]] = {("dyn3d.geometry", "dyn3d.render")}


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


def _imports(module: str, path: Path) -> Iterator[tuple[int, str]]:
    """(line, imported dyn3d module) for every import in the file, lazy ones included.

    ``from A import b`` counts as importing ``A.b`` when that is a module, else ``A``. String
    imports count too: ``importlib.import_module("dyn3d.…")`` and the values of a module-level
    dict in a module with a ``__getattr__`` (a lazy-attribute table).
    """
    tree = _parse(path)
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = _resolve_from(module, is_package, node)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield node.lineno, sub if sub in MODULES else base
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and ((isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                   or (isinstance(node.func, ast.Name)
                       and node.func.id in ("import_module", "__import__")))):
            yield node.lineno, node.args[0].value
    if any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body):
        for stmt in tree.body:
            if isinstance(stmt, ast.Assign | ast.AnnAssign) and isinstance(stmt.value, ast.Dict):
                for v in stmt.value.values:
                    if isinstance(v, ast.Constant) and isinstance(v.value, str):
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
        elif LAYERS[dst_key] > LAYERS[src_key]:
            out.append(f"{where} imports {target} [L{LAYERS[dst_key]} "
                       f"{LAYER_NAMES[LAYERS[dst_key]]}]: upward")
        elif (src_key, dst_key) in FORBIDDEN:
            out.append(f"{where} imports {target}: {src_key} must not import {dst_key}")
    return out


def test_imports_point_down_only():
    violations = [v for module, path in MODULES.items() for v in _layer_violations(module, path)]
    assert not violations, f"{len(violations)} import(s) against the layering:\n" + "\n".join(violations)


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


def _copies(path: Path) -> Iterator[tuple[int, str]]:
    numbers, strings, values = _spec_values()
    edges = spec.DELTA_D_EDGES
    # Δd edges, exact or rounded to 2-6 decimals, as a sequence; the first edge alone (√0.05 is
    # nothing else's number) exact or rounded to 4-6 decimals; SH_C0 exact or rounded to ≥ 6.
    edge_rows = {tuple(round(e, k) for e in edges) for k in range(2, 7)} | {tuple(edges)}
    single = {round(edges[0], k): "DELTA_D_EDGES" for k in (4, 5, 6)}
    single |= {e: "DELTA_D_EDGES" for e in edges}
    single |= {round(spec.SH_C0, k): "SH_C0" for k in range(6, 18)}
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
            found = list(dict.fromkeys(_copies(path)))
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
        "dyn3d.geometry.x [L2 geometry/render]", "dyn3d.cli.x [L8 apps]")]
