"""CAN frames -> physical signal values with cantools, from a DBC that may not be strictly valid.

`load_dbc_lenient` parses a DBC with cantools 45.1.0 (strict first). Real-world DBCs such as opendbc's
`mazda_2017.dbc` are rejected, so on failure it repairs, in memory only, the known classes of bad lines and
warns for each changed line:

- identifiers (message or signal names) that start with a digit: renamed to `_<name>` (more underscores if
  taken), consistently in every statement that references them (never inside quoted comments);
- one-line statements (VAL_, CM_, BA_, ...) missing the terminating ';': the ';' is added.

Lines that still do not parse are dropped one at a time (a dropped BO_ takes its SG_ lines with it), each with
a warning naming the line. A database that parses but fails cantools' strict checks (overlapping signals,
signals outside the frame) is loaded with `strict=False`, with a warning per offending message. A file from
which no message can be parsed raises `DbcLoadError` naming it.

`CanSignalDecoder` turns a block of frames into a wide table: one float64 column `<MESSAGE>.<SIGNAL>` per
signal of every message present (NaN in rows of other messages, unknown ids and frames that fail to decode),
decoding each distinct (id, dlc, payload) once with `Message.decode(..., decode_choices=False)`.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cantools
import numpy as np
from cantools.database.can import Database, Message

from pipeline.errors import OctoError
from stages.decode.params import DecodeParams

log = logging.getLogger(__name__)

_DEFAULTS = DecodeParams()
CAN_EFF_FLAG = 0x80000000  # SocketCAN: bit 31 of the id marks an extended (29-bit) frame
CAN_EFF_MASK = 0x1FFFFFFF

# Statements that end with ';' and are written on one line in practice (CM_ may span lines: quotes decide).
_TERMINATED = (
    "VAL_TABLE_", "VAL_", "CM_", "BA_DEF_DEF_REL_", "BA_DEF_DEF_", "BA_DEF_REL_", "BA_DEF_", "BA_REL_",
    "BA_", "SIG_VALTYPE_", "BO_TX_BU_", "SIG_GROUP_", "SG_MUL_VAL_", "SIG_TYPE_REF_", "SGTYPE_", "EV_",
    "ENVVAR_DATA_",
)
_STATEMENT_RE = re.compile(r"^\s*(?:[A-Z][A-Z0-9_]*_|VERSION)(?:\s|:|$)")
_TERMINATED_RE = re.compile(r"^\s*(" + "|".join(_TERMINATED) + r")\s+\S")
_BO_RE = re.compile(r"^BO_\s+(\d+)\s+([^\s:]+)\s*:")
_SG_RE = re.compile(r"^\s*SG_\s+([^\s:]+)")
_QUOTED_RE = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_SYNTAX_RE = re.compile(r"Invalid syntax at line (\d+), column (\d+)")


class DbcLoadError(OctoError):
    """A DBC file is missing, or no CAN message in it can be parsed."""


@dataclass(frozen=True)
class DbcWarning:
    """One repair or omission made while loading a DBC. `line` is 1-based in the file (None: whole file)."""

    line: int | None
    kind: str  # "renamed_identifier" | "added_terminator" | "dropped_line" | "not_strict"
    message: str


def _unquoted_spans(text: str) -> list[tuple[int, int]]:
    """(start, end) character spans of `text` outside double-quoted strings."""
    spans, pos = [], 0
    for m in _QUOTED_RE.finditer(text):
        spans.append((pos, m.start()))
        pos = m.end()
    spans.append((pos, len(text)))
    return spans


def _rename_digit_identifiers(lines: list[str], warnings: list[DbcWarning]) -> list[str]:
    """Prefix message and signal names that start with a digit with '_' wherever they appear unquoted."""
    kinds: dict[str, str] = {}
    taken: set[str] = set()
    for line in lines:
        bo, sg = _BO_RE.match(line), _SG_RE.match(line)
        name = bo.group(2) if bo else sg.group(1) if sg else None
        if name is not None:
            taken.add(name)
            if name[0].isdigit():
                kinds.setdefault(name, "message" if bo else "signal")
    if not kinds:
        return lines
    renames: dict[str, str] = {}
    for old in kinds:
        new = "_" + old
        while new in taken:
            new = "_" + new
        taken.add(new)
        renames[old] = new
    alternatives = "|".join(re.escape(n) for n in sorted(renames, key=len, reverse=True))
    pattern = re.compile(r"(?<!\w)(" + alternatives + r")(?!\w)")
    text = "\n".join(lines)
    out: list[str] = []
    changed: dict[int, set[str]] = {}
    pos = 0
    for start, end in _unquoted_spans(text):
        out.append(text[pos:start])
        segment = text[start:end]
        for m in pattern.finditer(segment):
            changed.setdefault(text.count("\n", 0, start + m.start()) + 1, set()).add(m.group(1))
        out.append(pattern.sub(lambda m: renames[m.group(1)], segment))
        pos = end
    out.append(text[pos:])
    for line_no in sorted(changed):
        for old in sorted(changed[line_no]):
            warnings.append(DbcWarning(
                line_no, "renamed_identifier",
                f"line {line_no}: {kinds[old]} name '{old}' starts with a digit; renamed to '{renames[old]}'",
            ))
    return "".join(out).split("\n")


def _add_missing_terminators(lines: list[str], warnings: list[DbcWarning]) -> list[str]:
    """Append ';' to one-line statements that lack it when the next non-blank line starts a new statement."""
    out = list(lines)
    for i, line in enumerate(lines):
        stripped = line.rstrip()
        if not _TERMINATED_RE.match(stripped) or stripped.endswith(";"):
            continue
        if len(re.findall(r'(?<!\\)"', stripped)) % 2:  # a string continues on the next line
            continue
        nxt = next((s for s in lines[i + 1:] if s.strip()), None)
        if nxt is None or _STATEMENT_RE.match(nxt):
            out[i] = stripped + " ;"
            keyword = stripped.split()[0]
            text = f"line {i + 1}: {keyword} statement lacked its terminating ';'; added"
            warnings.append(DbcWarning(i + 1, "added_terminator", text))
    return out


def _drop(lines: list[str], line_no: int, reason: str, warnings: list[DbcWarning]) -> None:
    """Blank line `line_no` (1-based; line numbers stay valid); a BO_ takes its SG_ lines along."""
    idx = line_no - 1
    dropped = [idx]
    if _BO_RE.match(lines[idx]):
        j = idx + 1
        while j < len(lines) and _SG_RE.match(lines[j]):
            dropped.append(j)
            j += 1
    for k in dropped:
        text = lines[k].strip()
        why = reason if k == idx else f"signal of the message dropped at line {line_no}"
        warnings.append(DbcWarning(k + 1, "dropped_line", f"line {k + 1} dropped ({why}): {text[:120]}"))
        lines[k] = ""


def _culprit_line(lines: list[str], line_no: int, column: int) -> int:
    """The line to drop for a syntax error reported at (line_no, column)."""
    if line_no > len(lines) or not lines[line_no - 1].strip():
        line_no = next((k + 1 for k in range(min(line_no, len(lines)) - 1, -1, -1) if lines[k].strip()), 0)
        return line_no
    if column <= len(lines[line_no - 1]) - len(lines[line_no - 1].lstrip()) + 1:
        # error at the start of a statement: an unterminated statement above is the usual cause
        prev = next((k for k in range(line_no - 2, -1, -1) if lines[k].strip()), None)
        if prev is not None and _TERMINATED_RE.match(lines[prev]) and not lines[prev].rstrip().endswith(";"):
            return prev + 1
    return line_no


def _message_line(lines: list[str], name: str) -> int | None:
    for i, line in enumerate(lines):
        m = _BO_RE.match(line)
        if m and m.group(2) == name:
            return i + 1
    return None


def _parse(text: str, strict: bool) -> Database:
    db = cantools.database.load_string(text, database_format="dbc", strict=strict)
    assert isinstance(db, Database)  # database_format="dbc" always gives a CAN database
    return db


def load_dbc_lenient(path: str | Path) -> tuple[Database, list[DbcWarning]]:
    """Parse a DBC with cantools, repairing or dropping bad lines instead of failing (see module docstring).

    Returns the database and the warnings (empty when the file parses strictly as is). Also logs them.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise DbcLoadError(f"{path}: cannot read the DBC file ({e}); check the rig bundle's dbc path.") from e
    text = raw.decode("cp1252", errors="replace")  # cantools' default DBC encoding
    try:
        db = _parse(text, strict=True)
    except Exception as first_error:  # cantools raises its own errors and, on odd input, plain Python ones
        log.info("%s: strict cantools parse failed (%s); repairing", path, first_error)
    else:
        if not db.messages:
            raise DbcLoadError(f"{path}: the DBC defines no CAN message (no BO_ line); check the file.")
        return db, []
    warnings: list[DbcWarning] = []
    lines = _add_missing_terminators(_rename_digit_identifiers(text.split("\n"), warnings), warnings)
    strict = True
    strict_error: Exception | None = None
    parsed: Database | None = None
    for _ in range(len(lines) + 2):
        try:
            parsed = _parse("\n".join(lines), strict=strict)
            break
        except Exception as e:
            syntax = _SYNTAX_RE.search(str(e))
            if syntax:
                culprit = _culprit_line(lines, int(syntax.group(1)), int(syntax.group(2)))
                if culprit:
                    _drop(lines, culprit, "still not valid DBC syntax", warnings)
                    continue
            elif strict:
                strict, strict_error = False, e
                continue
            else:
                names = [m.group(2) for m in map(_BO_RE.match, lines) if m]
                hit = max((n for n in names if re.search(rf"(?<!\w){re.escape(n)}(?!\w)", str(e))), key=len,
                          default=None)
                line_no = _message_line(lines, hit) if hit else None
                if line_no:
                    _drop(lines, line_no, f"cantools: {e}", warnings)
                    continue
            raise DbcLoadError(
                f"{path}: not a DBC cantools can parse ({e}); no message could be loaded."
            ) from e
    if parsed is None or not parsed.messages:
        raise DbcLoadError(
            f"{path}: no CAN message could be parsed from this DBC; check that it is a DBC file."
        )
    if strict_error is not None:
        for msg in parsed.messages:
            try:
                msg.refresh(strict=True)
            except Exception as e:
                warnings.append(DbcWarning(_message_line(lines, msg.name), "not_strict",
                                           f"message {msg.name}: {e} (loaded with strict=False)"))
            finally:
                msg.refresh(strict=False)
    for w in warnings:
        log.warning("%s: %s", path, w.message)
    return parsed, warnings


@dataclass
class CanDecodeStats:
    """Counts over every frame given to one decoder (indices are `first_index`-based row numbers)."""

    frames: int = 0
    frames_per_id: dict[int, int] = field(default_factory=dict)  # key: id (| CAN_EFF_FLAG if extended)
    decoded_frames: int = 0
    unknown_frames: int = 0
    unknown_ids: dict[int, int] = field(default_factory=dict)
    not_selected_frames: int = 0  # known id, but not among `messages` of the decoder
    failed_frames: int = 0
    failed_indices: list[int] = field(default_factory=list)
    failed_reasons: dict[str, int] = field(default_factory=dict)  # "<MESSAGE>: <cantools error>" -> count


class CanSignalDecoder:
    """Decode CAN frames with a cantools database into float64 signal columns.

    Args:
        db: the database (e.g. from `load_dbc_lenient`).
        messages: decode only these message names, and always emit their columns (a stable schema across
            chunks); None decodes every message in `db` and emits columns of those present in each call.
        max_indices: failed-frame indices kept in `stats.failed_indices` (default: `DecodeParams`); the
            counter keeps counting.
    """

    def __init__(self, db: Database, messages: Sequence[str] | None = None,
                 max_indices: int = _DEFAULTS.max_decoder_indices) -> None:
        self.db = db
        self.max_indices = max_indices
        self.stats = CanDecodeStats()
        self._by_key: dict[int, Message] = {
            m.frame_id | (CAN_EFF_FLAG if m.is_extended_frame else 0): m for m in db.messages
        }
        if messages is None:
            self._selected = set(self._by_key)
        else:
            unknown = [n for n in messages if n not in {m.name for m in db.messages}]
            if unknown:
                raise ValueError(
                    f"CAN messages {unknown} are not in the DBC; known: {sorted(m.name for m in db.messages)}"
                )
            self._selected = {k for k, m in self._by_key.items() if m.name in set(messages)}
        self._always = [self._by_key[k] for k in sorted(self._selected)] if messages is not None else []

    @staticmethod
    def columns_of(msg: Message) -> list[str]:
        """Column names of one message: '<MESSAGE>.<SIGNAL>' in the DBC's signal order (duplicates once)."""
        return list(dict.fromkeys(f"{msg.name}.{s.name}" for s in msg.signals))

    def decode(
        self,
        frame_ids: np.ndarray,
        data: np.ndarray,
        dlc: np.ndarray,
        is_extended: np.ndarray | None = None,
        first_index: int = 0,
    ) -> dict[str, np.ndarray]:
        """Decode N frames into {'<MESSAGE>.<SIGNAL>': (N,) float64}; NaN where the row is another message.

        `frame_ids` (N,) uint32, `data` (N, 8) uint8, `dlc` (N,) uint8 (values above 8 read as 8).
        `is_extended` (N,) bool; None: bit 31 set (SocketCAN CAN_EFF_FLAG) or an id above 0x7FF = extended.
        Counts go to `self.stats`; a failed frame's index is `first_index + row`.
        """
        ids = np.asarray(frame_ids).astype(np.uint32, copy=False)
        data = np.asarray(data)
        dlc = np.asarray(dlc)
        n = ids.shape[0]
        if ids.ndim != 1 or data.shape != (n, 8) or data.dtype != np.uint8 or dlc.shape != (n,):
            raise ValueError(
                f"CAN decode expects frame_ids (N,), data (N, 8) uint8, dlc (N,); got {ids.shape}, "
                f"{data.shape} {data.dtype}, {dlc.shape}"
            )
        raw_id = ids & CAN_EFF_MASK
        if is_extended is None:
            ext = ((ids & CAN_EFF_FLAG) != 0) | (raw_id > 0x7FF)
        else:
            ext = np.asarray(is_extended, dtype=bool)
        keys = raw_id.astype(np.int64) | np.where(ext, CAN_EFF_FLAG, 0)
        lengths = np.minimum(dlc.astype(np.int64), 8)
        st = self.stats
        st.frames += n
        columns: dict[str, np.ndarray] = {}
        for always in self._always:
            for name in self.columns_of(always):
                columns[name] = np.full(n, np.nan)
        if n == 0:
            return columns
        order = np.argsort(keys, kind="stable")
        uniq, starts, counts = np.unique(keys[order], return_index=True, return_counts=True)
        payload = np.ascontiguousarray(data).view("<u8").reshape(n)
        for key, start, count in zip(uniq.tolist(), starts.tolist(), counts.tolist(), strict=True):
            rows = order[start:start + count]
            st.frames_per_id[key] = st.frames_per_id.get(key, 0) + count
            msg = self._by_key.get(key)
            if msg is None:
                st.unknown_frames += count
                st.unknown_ids[key] = st.unknown_ids.get(key, 0) + count
                continue
            if key not in self._selected:
                st.not_selected_frames += count
                continue
            self._decode_message(msg, rows, payload, lengths, first_index, columns, n)
        return columns

    def _decode_message(self, msg: Message, rows: np.ndarray, payload: np.ndarray, lengths: np.ndarray,
                        first_index: int, columns: dict[str, np.ndarray], n: int) -> None:
        """Decode the rows of one message, each distinct (dlc, payload) once; fill its columns."""
        names = self.columns_of(msg)
        signal_names = [c.split(".", 1)[1] for c in names]
        cols = [columns.setdefault(c, np.full(n, np.nan)) for c in names]
        st = self.stats
        row_len = lengths[rows]
        distinct = np.unique(row_len).tolist()
        for length in distinct:
            sub = rows if len(distinct) == 1 else rows[row_len == length]
            mask = np.uint64(0xFFFFFFFFFFFFFFFF >> (64 - 8 * length)) if length else np.uint64(0)
            words, inverse, counts = np.unique(payload[sub] & mask, return_inverse=True, return_counts=True)
            values = np.full((words.shape[0], len(names)), np.nan)
            failed = np.zeros(words.shape[0], dtype=bool)
            for u, word in enumerate(words.tolist()):
                try:
                    decoded = msg.decode(word.to_bytes(8, "little")[:length], decode_choices=False)
                    if not isinstance(decoded, dict):
                        raise TypeError("container (AUTOSAR) messages are not decoded")
                except Exception as e:  # cantools DecodeError, or ValueError/KeyError on odd multiplexing
                    failed[u] = True
                    reason = f"{msg.name}: {e}"
                    st.failed_reasons[reason] = st.failed_reasons.get(reason, 0) + int(counts[u])
                    continue
                values[u] = [decoded.get(s, np.nan) for s in signal_names]
            for j, col in enumerate(cols):
                col[sub] = values[inverse, j]
            bad = sub[failed[inverse]]
            st.failed_frames += bad.shape[0]
            st.decoded_frames += sub.shape[0] - bad.shape[0]
            room = self.max_indices - len(st.failed_indices)
            if room > 0 and bad.shape[0]:
                st.failed_indices.extend((np.sort(bad)[:room] + first_index).tolist())
