"""Errors that mean "the input is wrong", as opposed to a bug: the CLI turns them into one line and exit 2."""


class DaftError(Exception):
    """Base of every error the user can fix by changing what they asked for."""


class SpecError(DaftError, ValueError):
    """An object batch, spec or spec description does not fit the data contract."""


class LayoutError(DaftError, ValueError):
    """An env was asked for an impossible layout (too many objects, negative counts, unknown split)."""


class DatasetError(DaftError):
    """A dataset file is missing, truncated, of another spec, or would be overwritten."""


class CheckpointError(DaftError):
    """A checkpoint (world model, encoder or policy) is missing, damaged, or of another spec or kind."""


def drop_retired(path: object, saved: dict, retired: dict, prefix: str, commit: str) -> dict:
    """``saved`` (a checkpoint's stored settings) less the ``retired`` options it carries, each mapped
    to the value that meant off; one that was on is a :class:`CheckpointError` naming ``prefix + key``."""
    kept = dict(saved)
    for key, off in retired.items():
        if key in kept and (value := kept.pop(key)) != off:
            raise CheckpointError(
                f"{path} was trained with {prefix}{key}={value!r}, an option since retired (it showed no gain); "
                f"only checkpoints with it off ({off!r}) load. Commit {commit} still has it"
            )
    return kept
