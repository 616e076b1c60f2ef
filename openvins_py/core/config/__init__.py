"""Configuration: OpenVINS ``estimator_config.yaml`` + Kalibr files <-> :class:`VioManagerOptions`.

Reads an OpenVINS ``estimator_config.yaml`` (OpenCV flavour: a first line ``%YAML:1.0`` is
accepted) and the Kalibr files it names (``relative_config_imu``, ``relative_config_imucam``,
relative to the config's folder). Every value is type-checked, every number finite and in the
range of its key; a bad value raises :class:`ConfigError` naming the file, the key and its
line. Unknown keys raise a :class:`ConfigWarning` with the closest known key. The writer
(:func:`save_config`) produces the same three files so that a saved configuration loads back
to equal options.

Modules (imports run downward): ``errors`` < ``yaml_io`` (OpenCV-YAML I/O) < ``values`` (one
value's type/finite/range check) < ``options`` (the option record) < ``schema`` (every key)
< ``kalibr`` (Kalibr chains) < ``load`` < ``save`` (save and diff); ``docs`` renders the key
tables of ``docs/configuration.md`` from the schema.
"""
from .errors import ConfigError, ConfigWarning
from .kalibr import calibration_to_yaml_dict, imu_to_yaml_dict
from .load import load_config, resolve_path, sync_shared_options
from .options import VERBOSITY_LEVELS, VioManagerOptions
from .save import diff_options, options_to_dict, save_config
from .schema import (CONFIG_FILE_NAME, IMU_FILE_NAME, IMUCAM_FILE_NAME, KEY_BY_NAME, KEYS, KNOWN_KEYS,
                     MASK_KEY_PATTERN, config_key_table)
from .values import Range, check_range, describe_value
from .yaml_io import OVERRIDES, YamlEntry, YamlMapping, read_yaml, write_yaml

__all__ = ["ConfigError", "ConfigWarning", "VERBOSITY_LEVELS", "VioManagerOptions", "load_config",
           "save_config", "options_to_dict", "resolve_path", "diff_options", "calibration_to_yaml_dict",
           "imu_to_yaml_dict", "sync_shared_options", "write_yaml", "read_yaml", "config_key_table",
           "KEYS", "KEY_BY_NAME", "KNOWN_KEYS", "MASK_KEY_PATTERN", "YamlEntry", "YamlMapping",
           "describe_value", "Range", "check_range", "OVERRIDES", "CONFIG_FILE_NAME", "IMU_FILE_NAME",
           "IMUCAM_FILE_NAME"]
