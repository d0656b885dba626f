"""Reading the project's YAML files (prompts, mixtures, stage configs) into validated models.

One path for all of them, so every malformed file fails the same way: a ``ConfigError`` whose
source is the file and whose field and value point at the problem.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from unified_vla.errors import ConfigError, from_pydantic

M = TypeVar("M", bound=BaseModel)


# What a hand-written project file may be: prompts, mixtures and configs are a few KB and some hundred nodes.
# Beyond these a file is refused before it is expanded (a "billion laughs" alias bomb expands 9 aliases of 9
# aliases into 10^9 nodes: any reader that walks the value would hang and run out of memory).
MAX_YAML_BYTES = 4 << 20
MAX_YAML_NODES = 100_000


def read_yaml_mapping(path: str | os.PathLike, kind: str) -> dict:
    """The top-level mapping of a YAML file (``kind`` names it in errors: "an embodiment file")."""
    path = Path(path)
    source = str(path)
    try:
        size = path.stat().st_size
        if size > MAX_YAML_BYTES:
            raise ConfigError("path", source, f"is {size} bytes; {kind} is a YAML file of at most {MAX_YAML_BYTES} bytes")
        raw = path.read_bytes()
    except OSError as err:
        raise ConfigError("path", source, f"cannot read the file ({err.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError("path", source, f"is not UTF-8 text (byte 0x{raw[err.start]:02x} at offset {err.start}); "
                          f"{kind} must be a UTF-8 YAML file") from None
    data = safe_load_yaml(text, source)
    if not isinstance(data, dict):
        raise ConfigError("(root)", data, f"{kind} must be a YAML mapping", source=source)
    return data


def safe_load_yaml(text: str, source: str, max_nodes: int = MAX_YAML_NODES):
    """``yaml.safe_load`` that refuses, with a ``ConfigError`` naming ``source``, a document whose aliases
    expand to more than ``max_nodes`` nodes or refer to themselves, and one nested deeper than Python's stack."""
    loader = None
    try:
        loader = yaml.SafeLoader(text)  # its reader refuses control characters right here
        node = loader.get_single_node()
        if node is None:
            return None
        _check_expanded_size(node, source, max_nodes)
        return loader.construct_document(node)
    except yaml.YAMLError as err:
        raise ConfigError("(yaml)", source, f"not valid YAML: {yaml_problem(err)}") from None
    except RecursionError:
        raise ConfigError("(yaml)", source, "nested too deeply to be a project file") from None
    finally:
        if loader is not None:
            loader.dispose()


def yaml_problem(err: yaml.YAMLError) -> str:
    """PyYAML's message on one line: what is wrong and where (its own text spans several lines)."""
    if isinstance(err, yaml.reader.ReaderError):
        return f"character #x{err.character:04x} at position {err.position} is not allowed"
    if isinstance(err, yaml.MarkedYAMLError) and err.problem:
        mark = err.problem_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        context = f"{err.context}, " if err.context else ""
        return f"{context}{err.problem}{where}"
    return " ".join(str(err).split())


def _check_expanded_size(root: yaml.Node, source: str, max_nodes: int) -> None:
    """Count the nodes the document expands to, each alias counted as a full copy, without expanding it."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def size(node: yaml.Node) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in open_nodes:
            raise ConfigError("(yaml)", source, f"an alias refers to a node that contains it (line {node.start_mark.line + 1}); "
                              "recursive documents are not accepted")
        open_nodes.add(key)
        total = 1
        if isinstance(node, yaml.SequenceNode):
            total += sum(size(child) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            total += sum(size(k) + size(v) for k, v in node.value)
        open_nodes.discard(key)
        sizes[key] = total
        if total > max_nodes:
            raise ConfigError("(yaml)", source, f"expands to more than {max_nodes} values (aliases of aliases, "
                              f"from line {node.start_mark.line + 1}): refused as an alias bomb")
        return total

    size(root)


def load_yaml_model(path: str | os.PathLike, model: type[M], kind: str, name_is_stem: bool = True) -> M:
    """Parse and validate a YAML file as ``model``; with ``name_is_stem`` its ``name`` must equal the file name."""
    path = Path(path)
    data = read_yaml_mapping(path, kind)
    try:
        validated = model.model_validate(data)
    except ValidationError as err:
        raise from_pydantic(err, source=str(path)) from None
    if name_is_stem and getattr(validated, "name") != path.stem:
        raise ConfigError("name", validated.name, f"must equal the file name '{path.stem}'", source=str(path))
    return validated
