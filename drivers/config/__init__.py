"""One configuration per setup: everything hardware-specific lives here.

The defaults of the schema *are* the simulator's setup (``configs/sim.toml`` spells them
out and a test keeps the two equal). A real arm is deployed by writing another TOML file
(see ``configs/real-arm.example.toml``), never by changing code.

- :mod:`drivers.config.schema`: one pydantic dataclass per table, each constraint on its field
- :mod:`drivers.config.relations`: what involves several keys, checked in one place
- :mod:`drivers.config.loading`: TOML to a validated configuration, one-line errors
  (:mod:`drivers.validation`, one level up, checks it against the devices and the arm)
- :mod:`drivers.config.explain`: allowed values as text, docs/CONFIG.md

Loading raises :class:`~drivers.errors.ConfigError` naming the full key
(``nodes.shoulder.rated_torque_nm``), the value and what is allowed.
"""

from drivers.config.loading import check_relations, config_from_toml, option_error, read_config
from drivers.config.schema import (
    DATA_DIR,
    DRIVE_NAMES,
    DRIVE_PDO_KEYS,
    ArmConfig,
    BusConfig,
    ControlConfig,
    DriveConfig,
    IdentifyConfig,
    Identity,
    LinkInertial,
    MappingEntry,
    ModelConfig,
    PathConfig,
    PdoConfig,
    ReturnConfig,
    SeekerConfig,
    SensorConfig,
    SimControlConfig,
    default_drives,
    drive_pdos,
)

__all__ = [
    "DATA_DIR",
    "DRIVE_NAMES",
    "DRIVE_PDO_KEYS",
    "ArmConfig",
    "BusConfig",
    "ControlConfig",
    "DriveConfig",
    "IdentifyConfig",
    "Identity",
    "LinkInertial",
    "MappingEntry",
    "ModelConfig",
    "PathConfig",
    "PdoConfig",
    "ReturnConfig",
    "SeekerConfig",
    "SensorConfig",
    "SimControlConfig",
    "check_relations",
    "config_from_toml",
    "default_drives",
    "drive_pdos",
    "option_error",
    "read_config",
]
