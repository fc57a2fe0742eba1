"""Error hierarchy: every failure the package reports on purpose is a `RewagError`."""


class RewagError(Exception):
    """Base class of all errors raised on purpose by rewag_ros."""


class ConfigError(RewagError):
    """A configuration file or value is invalid (unknown key, wrong type, out of range)."""


class ShapeError(RewagError, ValueError):
    """An array or tensor has the wrong shape or dtype at a public entry point."""


class GeometryError(RewagError, ValueError):
    """A coordinate, frame or tile-grid operation got impossible input."""


class RegistryError(RewagError, KeyError):
    """A name was looked up in a registry that does not hold it."""

    def __str__(self):
        return str(self.args[0]) if self.args else ''


class ModelError(RewagError):
    """Weights do not match the model (missing/unexpected keys, shape mismatch)."""


class DatabaseError(RewagError):
    """A tile database is missing, corrupt or incompatible with the model or geometry."""


class ImageryError(RewagError):
    """Satellite imagery cannot be read or has an unsupported layout or CRS."""


class BagError(RewagError):
    """A rosbag2 cannot be read or written, or lacks the topics a tool needs."""


class SimError(RewagError):
    """The simulator was asked for something it cannot build or render."""


class DataError(RewagError):
    """A training/evaluation data set (VIGOR layout) is malformed."""


class LocalizationError(RewagError):
    """The localizer cannot run an update yet (e.g. no heading received)."""


def check_registry(registry, name, what):
    """Return ``registry[name]`` or raise `RegistryError` listing the valid choices."""
    try:
        return registry[name]
    except KeyError:
        valid = ', '.join(sorted(map(str, registry)))
        raise RegistryError(f'unknown {what} {name!r}; valid choices: {valid}') from None
