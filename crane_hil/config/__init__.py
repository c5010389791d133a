"""The run configuration: the schema (each key's default, allowed values and reason, once) in
:mod:`.schema`, loading with precedence CLI > environment > file > defaults in :mod:`.loading`."""

from crane_hil.config.loading import load_config, parse_assignment
from crane_hil.config.schema import Config

__all__ = ["Config", "load_config", "parse_assignment"]
