"""Project exception types. Every message names the file, the problem and the fix."""

from __future__ import annotations


class OctoError(Exception):
    """Base class of every error the pipeline raises on purpose (the CLI prints these without a traceback)."""


class ConfigError(OctoError):
    """A params.yaml / rig.yaml section is missing, has an unknown key, or a value of the wrong type."""


class BagError(OctoError):
    """A bag cannot be opened or read."""


class BagTruncatedError(BagError):
    """A bag ended early or holds a corrupt record; every message before `offset` was delivered.

    Attributes:
        path: the file that is damaged.
        offset: byte offset of the first unreadable record.
        messages_read: messages delivered before the damage.
        lost: a human-readable description of what could not be read.
    """

    def __init__(self, path: str, offset: int, messages_read: int, lost: str) -> None:
        self.path, self.offset, self.messages_read, self.lost = path, offset, messages_read, lost
        self.partial: dict = {}  # filled by readers that summarise what was readable
        super().__init__(
            f"{path}: bag is truncated or corrupt at byte offset {offset}: {lost}. "
            f"{messages_read} messages before that offset were read. "
            "Re-copy the recording if possible; otherwise the readable part is usable as is."
        )


class SchemaConflictError(OctoError):
    """A message definition embedded in a bag contradicts ours in a way that makes decoding unsafe."""


class ShardError(OctoError):
    """A shard directory is incomplete (no valid manifest), of an unknown schema version, or unreadable."""
