"""What a model file is, read from its bytes: the cheap checks that run before TensorFlow loads.

:func:`check_model_file` looks at a model file the way the runtime that reads it would, but reads
only headers and tables of contents (no weights), so a command can call it right after parsing its
options and fail in a moment, with one line that names the file and what is wrong:

- **misnamed**: the first bytes say what a file is (a zip is a ``.keras`` archive, the HDF5
  signature a ``.weights.h5`` or the original's ``.h5``, ``TFL3`` at byte 4 a TFLite model, an XML
  prolog an OpenVINO IR); a file whose extension says otherwise is named with what it is and what
  to rename it to;
- **truncated**: the zip directory at the end of a ``.keras``, the end-of-file address in an HDF5
  superblock, the top-level protobuf fields of an ``.onnx`` or a ``saved_model.pb``, the offsets of
  a TFLite flatbuffer and the weight offsets an OpenVINO ``.xml`` gives into its ``.bin``;
- **missing companion**: an OpenVINO ``.xml`` without its ``.bin``, a SavedModel folder without
  ``variables/`` (or one of its shards).

This module imports no TensorFlow, Keras or h5py. The loaders (``runtime.loading``,
``runtime.predictors``, ``weights.loading``, ``weights.original``) call it too, so every path to a
model gets the same errors. :class:`ModelLoadError` (the error of every model file that cannot be
used) lives here, the lowest layer that raises it.

Example:
    >>> check_model_file("m.keras")  # doctest: +SKIP
    ModelFormatError: m.keras is an HDF5 weights file, not a .keras archive: rename it m.weights.h5
"""
import mmap
import os
import re
import stat
import struct
import xml.etree.ElementTree as ElementTree
import zipfile


class ModelLoadError(ValueError):
    """A weights file or exported model cannot be used; the message names the file."""


class ModelFormatError(ModelLoadError):
    """A model file that is truncated, misnamed or missing a companion file; the message names the
    file, what it is and what is wrong."""


ZIP_SIGNATURES = (b"PK\x03\x04", b"PK\x05\x06")  # a zip with members; an empty zip
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
TFLITE_IDENTIFIER = b"TFL3"  # the flatbuffer file identifier, at bytes 4..8
KERAS_ARCHIVE_MEMBERS = ("config.json", "model.weights.h5")  # what keras.saving writes into a .keras
SAVED_MODEL_SHARD = re.compile(r"variables\.data-(\d{5})-of-(\d{5})")

# kind -> (what it is, the extension it takes)
KINDS = {
    "keras": ("a .keras archive", ".keras"),
    "hdf5": ("an HDF5 weights file", ".weights.h5"),
    "onnx": ("an ONNX model", ".onnx"),
    "openvino": ("an OpenVINO IR .xml", ".xml"),
    "tflite": ("a TFLite model", ".tflite"),
    "saved_model": ("a SavedModel folder", ""),
}
# Extension -> kind; the first that matches wins (".weights.h5" is an ".h5").
EXTENSION_KINDS = ((".keras", "keras"), (".h5", "hdf5"), (".onnx", "onnx"), (".xml", "openvino"), (".tflite", "tflite"))
_KNOWN_SUFFIXES = (".weights.h5", ".h5", ".keras", ".onnx", ".xml", ".tflite")
_HEAD_BYTES = 64


def kind_for_name(path):
    """The kind of model file its name promises (``keras``, ``hdf5``, ``onnx``, ``openvino``, ``tflite``), or None."""
    lowered = os.fspath(path).lower()
    return next((kind for suffix, kind in EXTENSION_KINDS if lowered.endswith(suffix)), None)


def sniff_kind(head):
    """The kind of model file its first bytes say it is, or None when they do not say.

    An ONNX model and a ``saved_model.pb`` are plain protobuf, which has no signature: None.

    Args:
        head (bytes): the first bytes of the file (8 are enough).
    """
    if head.startswith(ZIP_SIGNATURES):
        return "keras"
    if head.startswith(HDF5_SIGNATURE):
        return "hdf5"
    if head[4:8] == TFLITE_IDENTIFIER:
        return "tflite"
    text = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if text.startswith((b"<?xml", b"<net")):
        return "openvino"
    return None


def renamed(path, kind):
    """``path`` with the extension that ``kind`` takes in place of its own (``m.keras`` -> ``m.weights.h5``)."""
    path = os.fspath(path)
    stem = os.path.splitext(path)[0]  # an unknown extension goes too: m.pt -> m.keras
    for suffix in _KNOWN_SUFFIXES:
        if path.lower().endswith(suffix):
            stem = path[: -len(suffix)]
            break
    return stem + KINDS[kind][1]


def check_model_file(path, expected=None):
    """Checks, cheaply, that ``path`` is a complete model file of the kind its name says.

    Reads headers only (for an OpenVINO IR its ``.xml``), never the weights, and imports no
    TensorFlow. The loaders call it before they open a file; commands may call it first thing.

    Args:
        path (str | os.PathLike): a ``.keras``, ``.weights.h5`` / ``.h5``, ``.onnx``, ``.xml``,
            ``.tflite`` file or a SavedModel folder.
        expected (str | None): the kind the caller will read it as (a key of :data:`KINDS`);
            default from the name (a folder is a SavedModel).

    Returns:
        str: the kind (a key of :data:`KINDS`).

    Raises:
        FileNotFoundError: nothing is at ``path``.
        ModelFormatError: the file is of another kind than its name says (what it is and what to
            rename it to), truncated, damaged, empty, not a regular file, or missing a companion.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        if expected not in (None, "saved_model"):
            raise ModelFormatError(f"{path}: a folder, not {KINDS[expected][0]}")
        _check_saved_model(path)
        return "saved_model"
    if not os.path.exists(path):
        raise FileNotFoundError(f"model not found: {path}")
    if expected == "saved_model":
        raise ModelFormatError(f"{path}: a file, not a SavedModel (a folder holding saved_model.pb and variables/)")
    if not stat.S_ISREG(os.stat(path).st_mode):
        raise ModelFormatError(f"{path}: not a regular file (a device, pipe or socket); give a model file")
    expected = expected or kind_for_name(path)
    head = _read_head(path)
    actual = sniff_kind(head)
    if expected is None:
        hint = f"; it is {KINDS[actual][0]}: rename it {os.path.basename(renamed(path, actual))}" if actual else ""
        raise ModelFormatError(f"{path}: unknown model format (expected .keras, .weights.h5, a SavedModel folder, .onnx, "
                               f".xml or .tflite){hint}")  # fmt: skip
    if not head:
        raise ModelFormatError(f"{path}: an empty file (0 bytes), not {KINDS[expected][0]}")
    if actual is not None and actual != expected:
        raise ModelFormatError(f"{path} is {KINDS[actual][0]}, not {KINDS[expected][0]}: rename it "
                               f"{os.path.basename(renamed(path, actual))}")  # fmt: skip
    _CHECKS[expected](path, head)
    return expected


def _read_head(path):
    try:
        with open(path, "rb") as file:
            return file.read(_HEAD_BYTES)
    except OSError as error:
        raise ModelFormatError(f"{path}: cannot be read ({error.strerror or error})") from error


def _not_this_kind(path, head, kind, signatures, signature_text):
    """The error for a file without its kind's signature: truncated when it is the signature's start."""
    if any(len(head) < len(signature) and signature.startswith(head) for signature in signatures):
        return ModelFormatError(f"{path}: {KINDS[kind][0]}, truncated ({len(head)} bytes)")
    name = "an HDF5 file" if kind == "hdf5" else KINDS[kind][0]
    return ModelFormatError(f"{path}: not {name} ({signature_text}; this file starts with {head[:8]!r})")


# --------------------------------------------------------------------------- .keras


def _check_keras(path, head):
    if not head.startswith(ZIP_SIGNATURES):
        raise _not_this_kind(path, head, "keras", ZIP_SIGNATURES, "a .keras archive is a zip file")
    if not zipfile.is_zipfile(path):
        raise ModelFormatError(f"{path}: a truncated or damaged .keras archive ({os.path.getsize(path)} bytes; the zip "
                               "directory at its end is missing); save or copy the model again")  # fmt: skip
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
    except (zipfile.BadZipFile, OSError) as error:
        raise ModelFormatError(f"{path}: a damaged .keras archive ({error})") from error
    missing = [name for name in KERAS_ARCHIVE_MEMBERS if name not in names]
    if missing:
        raise ModelFormatError(f"{path}: a zip file but not a .keras archive (no {' or '.join(missing)} inside)")


# --------------------------------------------------------------------------- HDF5


def hdf5_end_of_file(path):
    """The end-of-file address an HDF5 superblock at byte 0 records (its base address added), or None.

    Superblock layouts from the HDF5 File Format Specification, section II.A: versions 0 and 1
    keep the addresses after 24 (28) bytes of version fields and tree sizes, versions 2 and 3
    after 12; each address has the file's "size of offsets" bytes.
    """
    with open(path, "rb") as file:
        block = file.read(96)
    if len(block) < 12:
        return None
    version = block[8]
    if version in (0, 1):
        offset_size, start = block[13], (24 if version == 0 else 28)
    elif version in (2, 3):
        offset_size, start = block[9], 12
    else:
        return None
    if offset_size not in (2, 4, 8) or len(block) < start + 3 * offset_size:
        return None
    base, end = (int.from_bytes(block[start + k * offset_size: start + (k + 1) * offset_size], "little")
                 for k in (0, 2))  # fmt: skip
    return base + end


def _check_hdf5(path, head):
    if not head.startswith(HDF5_SIGNATURE):
        raise _not_this_kind(path, head, "hdf5", (HDF5_SIGNATURE,),
                             "a .weights.h5, or the original's .h5, starts with the HDF5 signature")  # fmt: skip
    size = os.path.getsize(path)
    end = hdf5_end_of_file(path)
    if end is None:
        raise ModelFormatError(f"{path}: a truncated or damaged HDF5 file ({size} bytes; its superblock is unreadable)")
    if size < end:
        raise ModelFormatError(f"{path}: a truncated HDF5 file ({size} bytes of the {end} its header records); "
                               "copy or save it again")  # fmt: skip


# --------------------------------------------------------------------------- protobuf (.onnx, saved_model.pb)


class _ProtobufError(Exception):
    def __init__(self, reason, truncated, fields_read):
        super().__init__(reason)
        self.truncated = truncated
        self.fields_read = fields_read


def protobuf_fields(data, first_fields=None):
    """The top-level field numbers of a serialised protobuf message, checking that each field ends
    inside the data (the wire format: a varint tag, then a varint, 8, 4 or a varint length of bytes).

    Protobuf has no signature and much text is valid wire format, so ``first_fields`` says which
    fields the message may start with: serialisers write fields in number order, so a real file
    starts with one of its schema's fields. Later unknown fields are allowed (newer versions).

    Args:
        data (bytes | mmap.mmap): the message.
        first_fields (dict[int, int] | None): {field number: wire type} the first field must be one of.

    Returns:
        set[int]: the field numbers found.

    Raises:
        _ProtobufError: a field runs past the end (``truncated``) or is not valid wire format.
    """
    fields, position, size = set(), 0, len(data)

    def varint():
        nonlocal position
        value = shift = 0
        while True:
            if position >= size:
                raise _ProtobufError(f"a varint at byte {position} runs past the end", True, len(fields))
            byte = data[position]
            position += 1
            value |= (byte & 0x7F) << shift
            if byte < 0x80:
                return value
            shift += 7
            if shift > 63:
                raise _ProtobufError(f"an over-long varint ending at byte {position}", False, len(fields))

    while position < size:
        start = position
        tag = varint()
        number, wire_type = tag >> 3, tag & 7
        if number == 0 or wire_type not in (0, 1, 2, 5) or (
            start == 0 and first_fields is not None and first_fields.get(number) != wire_type
        ):
            raise _ProtobufError(f"byte {start} is not a field tag", False, len(fields))
        length = {1: 8, 5: 4}.get(wire_type, 0)
        if wire_type == 0:
            varint()
        elif wire_type == 2:
            length = varint()
        if position + length > size:
            raise _ProtobufError(f"field {number} declares {length} bytes at byte {position}; the file ends "
                                 f"after {size}", True, len(fields))  # fmt: skip
        position += length
        fields.add(number)
    return fields


def _check_protobuf(path, what, schema, required_field, required_name):
    size = os.path.getsize(path)
    with open(path, "rb") as file, mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as data:
        try:
            fields = protobuf_fields(data, schema)
        except _ProtobufError as error:
            if error.fields_read == 0 and not error.truncated:
                raise ModelFormatError(f"{path}: not {what} (not a protobuf message; it starts with "
                                       f"{bytes(data[:8])!r})") from None  # fmt: skip
            state = "truncated" if error.truncated else "damaged"
            raise ModelFormatError(f"{path}: {what}, {state} ({size} bytes; {error})") from None
    if required_field not in fields:
        raise ModelFormatError(f"{path}: not {what} (a protobuf message without its {required_name})")


# Top-level fields (number: wire type) of onnx.proto's ModelProto (graph = 7) and of TensorFlow's
# saved_model.proto SavedModel (meta_graphs = 2); 0 is a varint, 2 length-delimited.
ONNX_MODEL_FIELDS = {1: 0, 2: 2, 3: 2, 4: 2, 5: 0, 6: 2, 7: 2, 8: 2, 14: 2, 20: 2, 25: 2, 26: 2}
SAVED_MODEL_FIELDS = {1: 0, 2: 2}


def _check_onnx(path, head):
    _check_protobuf(path, "an ONNX model", ONNX_MODEL_FIELDS, 7, "graph")


# --------------------------------------------------------------------------- SavedModel


def _check_saved_model(path):
    graph = os.path.join(path, "saved_model.pb")
    if not os.path.isfile(graph):
        raise ModelFormatError(f"{path}: a folder but not a SavedModel (no saved_model.pb)")
    if os.path.getsize(graph) == 0:
        raise ModelFormatError(f"{graph}: an empty file (0 bytes), not a SavedModel graph")
    _check_protobuf(graph, "a SavedModel graph", SAVED_MODEL_FIELDS, 2, "meta_graphs")
    variables = os.path.join(path, "variables")
    if not os.path.isdir(variables):
        raise ModelFormatError(f"{path}: a SavedModel without its variables/ folder (its weights); copy the whole "
                               "folder that export.py wrote")  # fmt: skip
    if not os.path.isfile(os.path.join(variables, "variables.index")):
        raise ModelFormatError(f"{path}: a SavedModel without variables/variables.index (its weights' index); copy "
                               "the whole folder that export.py wrote")  # fmt: skip
    shards = [SAVED_MODEL_SHARD.fullmatch(name) for name in os.listdir(variables)]
    shards = [(int(match[1]), int(match[2])) for match in shards if match]
    totals = {total for _, total in shards}
    if not shards or len(totals) != 1:
        raise ModelFormatError(f"{path}: a SavedModel without its weights (no single set of "
                               "variables/variables.data-NNNNN-of-NNNNN files)")  # fmt: skip
    total = totals.pop()
    missing = sorted(set(range(total)) - {index for index, _ in shards})
    if missing:
        raise ModelFormatError(f"{path}: a SavedModel missing variables/variables.data-{missing[0]:05d}-of-{total:05d}"
                               f"{f' and {len(missing) - 1} more shards' if len(missing) > 1 else ''}")  # fmt: skip


# --------------------------------------------------------------------------- OpenVINO IR


def openvino_weights_path(path):
    """The ``.bin`` an OpenVINO ``.xml`` reads its weights from: the same name, side by side."""
    return os.path.splitext(os.fspath(path))[0] + ".bin"


def _check_openvino(path, head):
    if sniff_kind(head) != "openvino":
        raise _not_this_kind(path, head, "openvino", (b"<?xml",), "an OpenVINO IR .xml starts with an XML prolog or <net>")
    try:
        root = ElementTree.parse(path).getroot()
    except ElementTree.ParseError as error:
        raise ModelFormatError(f"{path}: a truncated or damaged OpenVINO .xml ({error})") from None
    if root.tag != "net":
        raise ModelFormatError(f"{path}: an XML file but not an OpenVINO IR (its root element is <{root.tag}>, "
                               "not <net>)")  # fmt: skip
    needed = 0
    for data in root.iter("data"):
        offset, size = data.get("offset"), data.get("size")
        if offset is not None and size is not None:
            try:
                needed = max(needed, int(offset) + int(size))
            except ValueError:
                raise ModelFormatError(f"{path}: a damaged OpenVINO .xml (weight offset {offset!r}, size {size!r})") from None
    if not needed:
        return
    weights = openvino_weights_path(path)
    if not os.path.isfile(weights):
        raise ModelFormatError(f"{path}: its weights file {os.path.basename(weights)} is missing (an OpenVINO IR is "
                               f"the .xml and the .bin of the same name, side by side; expected {weights})")  # fmt: skip
    size = os.path.getsize(weights)
    if size < needed:
        raise ModelFormatError(f"{weights}: truncated ({size} bytes; {os.path.basename(path)} reads weights up to byte "
                               f"{needed})")  # fmt: skip


# --------------------------------------------------------------------------- TFLite


class FlatbufferError(Exception):
    """An offset of a flatbuffer that points outside it."""


# The tables of TensorFlow Lite's schema (tensorflow/compiler/mlir/lite/schema/schema.fbs) that hold
# offsets: {field index: ("table", schema) | ("tables", schema) | ("vector", element bytes) | ("string",)}.
# Union fields (operator options) and quantisation tables are not followed: they are small.
_TENSOR_MAP = {0: ("string",)}
_TFLITE_SCHEMA = {
    "Model": {1: ("tables", "OperatorCode"), 2: ("tables", "SubGraph"), 3: ("string",), 4: ("tables", "Buffer"),
              5: ("vector", 4), 6: ("tables", "Metadata"), 7: ("tables", "SignatureDef")},
    "OperatorCode": {1: ("string",)},
    "SubGraph": {0: ("tables", "Tensor"), 1: ("vector", 4), 2: ("vector", 4), 3: ("tables", "Operator"),
                 4: ("string",)},
    "Tensor": {0: ("vector", 4), 3: ("string",), 7: ("vector", 4)},
    "Operator": {1: ("vector", 4), 2: ("vector", 4), 5: ("vector", 1), 7: ("vector", 1), 8: ("vector", 4)},
    "Buffer": {0: ("vector", 1)},
    "Metadata": {0: ("string",)},
    "SignatureDef": {0: ("tables", "TensorMap"), 1: ("tables", "TensorMap"), 2: ("string",)},
    "TensorMap": _TENSOR_MAP,
}  # fmt: skip


class _Flatbuffer:
    """Bounds-checked reads of a flatbuffer (little-endian; tables reach their fields through a vtable)."""

    def __init__(self, data):
        self.data, self.size = data, len(data)

    def unpack(self, form, position, what):
        width = struct.calcsize(form)
        if position < 0 or position + width > self.size:
            raise FlatbufferError(f"{what} at byte {position} lies beyond the end")
        return struct.unpack_from(form, self.data, position)[0]

    def field_positions(self, table, what):
        """{field index: where its value is} of the table at ``table``."""
        vtable = table - self.unpack("<i", table, what)
        vtable_size = self.unpack("<H", vtable, f"{what}'s vtable")
        if table + self.unpack("<H", vtable + 2, f"{what}'s vtable") > self.size:
            raise FlatbufferError(f"{what} at byte {table} lies beyond the end")
        offsets = (self.unpack("<H", vtable + 4 + 2 * index, f"{what}'s vtable") for index in range((vtable_size - 4) // 2))
        return {index: table + offset for index, offset in enumerate(offsets) if offset}

    def target(self, position, what):
        return position + self.unpack("<I", position, what)

    def vector(self, position, element_size, what):
        """(start, length) of the vector whose offset is at ``position``, checked to end inside the data."""
        start = self.target(position, what)
        length = self.unpack("<I", start, what)
        if start + 4 + length * element_size > self.size:
            raise FlatbufferError(f"{what} ({length} x {element_size} bytes at byte {start}) runs past the end")
        return start + 4, length


def check_tflite_flatbuffer(data):
    """Checks that every offset of a TFLite flatbuffer's tables, vectors and strings (and each large
    model's external buffer) lies inside ``data``.

    Args:
        data (bytes | mmap.mmap): the whole ``.tflite`` file.

    Raises:
        FlatbufferError: naming what lies beyond the end.
    """
    buffer = _Flatbuffer(data)
    pending = [(buffer.target(0, "the root table offset"), "Model")]
    while pending:
        table, schema = pending.pop()
        fields = buffer.field_positions(table, schema)
        if schema == "Buffer" and 1 in fields and 2 in fields:  # the data of a model over 2 GB, after the flatbuffer
            offset, size = buffer.unpack("<Q", fields[1], "a buffer offset"), buffer.unpack("<Q", fields[2], "a buffer size")
            if offset > 1 and offset + size > buffer.size:
                raise FlatbufferError(f"a weights buffer ({size} bytes at byte {offset}) runs past the end")
        for index, (kind, *detail) in _TFLITE_SCHEMA[schema].items():
            if index not in fields:
                continue
            what = f"{schema} field {index}"
            if kind == "string":
                buffer.vector(fields[index], 1, what)
            elif kind == "vector":
                buffer.vector(fields[index], detail[0], what)
            else:
                start, length = buffer.vector(fields[index], 4, what)
                pending.extend((buffer.target(start + 4 * item, what), detail[0]) for item in range(length))


def _check_tflite(path, head):
    if head[4:8] != TFLITE_IDENTIFIER:
        raise _not_this_kind(path, head, "tflite", (), "a TFLite model carries 'TFL3' at byte 4")
    with open(path, "rb") as file, mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as data:
        try:
            check_tflite_flatbuffer(data)
        except FlatbufferError as error:
            raise ModelFormatError(f"{path}: a truncated or damaged TFLite model ({len(data)} bytes; {error})") from None


_CHECKS = {"keras": _check_keras, "hdf5": _check_hdf5, "onnx": _check_onnx, "openvino": _check_openvino,
           "tflite": _check_tflite}  # fmt: skip
