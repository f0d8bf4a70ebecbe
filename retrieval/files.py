"""Result files: atomic writes, and JSON/YAML mappings read strictly.

Every result file of the project is written through :func:`atomic_path` (or
:func:`write_atomic`, :func:`write_mapping`), so a reader never sees half a file. The lowest
layer (the standard library only; PyYAML for YAML files): the scenario format, robots, the
benchmark and the episode runner all write through it.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
from pathlib import Path

from retrieval.errors import ValidationError

__all__ = ["atomic_path", "write_atomic", "read_mapping", "write_mapping"]


@contextlib.contextmanager
def atomic_path(path):
    """A temporary path beside ``path`` (same suffix) that replaces ``path`` on success.

    Write the file to the yielded path; when the block ends normally it is renamed over
    ``path`` (one atomic step), otherwise it is removed, so ``path`` never holds half a file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_atomic(path, text):
    """Write ``text`` to ``path`` through a temporary file in the same folder."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(text)


# YAML 1.2 floats: PyYAML follows YAML 1.1, where ``1e-3`` (no dot) is the *string* "1e-3".
# A strict reader would refuse it as "not a number", so exponent floats resolve as in 1.2.
_YAML12_FLOAT = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)
_YAML_LOADER = None


def _yaml_loader():
    """A SafeLoader with YAML 1.2 floats that refuses duplicate keys (PyYAML keeps the last)."""
    global _YAML_LOADER
    if _YAML_LOADER is None:
        import yaml  # 13 ms at import: only YAML files pay it (`retrieval plan NAME` does not)

        class Loader(yaml.SafeLoader):
            def construct_mapping(self, node, deep=False):
                seen = set()
                for key_node, _ in node.value:
                    key = self.construct_object(key_node, deep=deep)
                    if isinstance(key, (str, int, float, bool)) and key in seen:
                        raise yaml.constructor.ConstructorError(
                            None, None, f"duplicate key {key!r}", key_node.start_mark
                        )
                    seen.add(key)
                return super().construct_mapping(node, deep=deep)

        Loader.add_implicit_resolver(
            "tag:yaml.org,2002:float", _YAML12_FLOAT, list("-+0123456789.")
        )
        Loader.add_constructor(
            yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, Loader.construct_mapping
        )
        _YAML_LOADER = Loader
    return _YAML_LOADER


def _json_pairs(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def _is_yaml(path):
    return path.suffix.lower() in (".yaml", ".yml")


def read_mapping(path, field="path"):
    """Parse a JSON or YAML file (by suffix); a parse error names ``field`` and the path.

    Duplicate keys are parse errors (both parsers would silently keep the last one), and YAML
    exponent floats such as ``1e-3`` are numbers (YAML 1.2), not strings.

    Raises
    ------
    ValidationError
        ``field`` = the path, with the parser's first line (and the line and column in YAML).
    """
    path = Path(path)
    text = path.read_text()
    try:
        if _is_yaml(path):
            import yaml  # 13 ms at import: only YAML files pay it

            return yaml.load(text, Loader=_yaml_loader())  # noqa: S506 - a SafeLoader subclass
        return json.loads(text, object_pairs_hook=_json_pairs)
    except Exception as e:  # noqa: BLE001 - any parse error becomes one named message
        problem = getattr(e, "problem", None)
        mark = getattr(e, "problem_mark", None)
        if problem:
            first = problem + (f" (line {mark.line + 1}, column {mark.column + 1})" if mark else "")
        else:
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValidationError(field, str(path), f"cannot parse: {first}") from None


def write_mapping(path, data):
    """Write ``data`` atomically as JSON, or YAML for ``.yaml``/``.yml``."""
    path = Path(path)
    if _is_yaml(path):
        import yaml  # 13 ms at import: only YAML files pay it

        text = yaml.safe_dump(data, sort_keys=False)
    else:
        text = json.dumps(data, indent=2)
    write_atomic(path, text)
