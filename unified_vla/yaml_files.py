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


def read_yaml_mapping(path: str | os.PathLike, kind: str) -> dict:
    """The top-level mapping of a YAML file (``kind`` names it in errors: "an embodiment file")."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError("path", source, f"cannot read the file ({err.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError("(yaml)", source, f"not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError("(root)", data, f"{kind} must be a YAML mapping", source=source)
    return data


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
