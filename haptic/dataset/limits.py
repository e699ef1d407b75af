"""Every size limit on what haptic reads, in one place.

A file can declare far more than it stores (HDF5 allocates nothing for a dataset of 10^9
rows until it is written, a zip entry can inflate a thousandfold), so every reader checks
the declared sizes against these limits from the metadata *before* it reads any data.
Each limit is far above anything the rig or the published dataset produces; what a file
may declare under them costs at most the memory stated next to it.
"""

from __future__ import annotations

#: rows of a packed file; ``load_arrays`` needs ~117 KB of tactile per row, so a pack at
#: the limit takes ~2.4 GB to load (the published dataset: 1800 rows)
MAX_PACK_ROWS = 20_000
#: samples of one raw stream of a grasp file (100 Hz for 2.7 hours)
MAX_RAW_SAMPLES = 1_000_000
#: bytes of one raw dataset as declared (a 28 x 50 uint8 tactile stream: 90 000 frames)
MAX_RAW_DATASET_BYTES = 128 * 2**20
#: bytes of one attribute, and attributes per object (the JSON attributes are ~2 KB)
MAX_ATTR_BYTES = 2**20
MAX_ATTRS = 256
#: bytes of one text value: a text attribute (label, uuid, source, ...), a pack's label,
#: id, group or file name. Read within the bound (a 10 MB label is refused undecoded);
#: a JSON attribute (rig_json, ep_json, ...) may hold MAX_ATTR_BYTES
MAX_TEXT_BYTES = 16_384
#: what one string of a pack counts towards MAX_DECLARED_BYTES: the ids and hashes haptic
#: writes are 36-64 bytes, and a longer string's bytes are stored in the file itself
STRING_DECLARED_BYTES = 64
#: bytes of a path held in an attribute (a pack's source_path)
MAX_PATH_BYTES = 4096
#: values of one text attribute (haptic writes scalars)
MAX_TEXT_ITEMS = 16
#: members of one group that a reader lists (a grasp's raw group holds 4)
MAX_GROUP_MEMBERS = 4096

#: THE budget of one file: the sum over all its datasets of what they declare (shape x
#: item size; a string counted at STRING_DECLARED_BYTES), checked before any data is read. The
#: per-dataset limits above alone let a 2.2 MB grasp file of gzipped zeros declare 17 raw
#: datasets of 128 MB (2.5 GB to validate). 256 MiB holds a pack of ~2250 rows (the
#: published dataset: 1800 rows, ~204 MiB) and any grasp file the rig writes (~1 MB
#: declared); at the budget the reading commands peaked at 0.36-0.56 GB (docs/dataset.md,
#: "Bad input")
MAX_DECLARED_BYTES = 256 * 2**20
#: the resample step counts a grasp's resample_json may ask validate to re-derive (the
#: schema's are 41 and 21); validate allocates steps x 28 x 50 floats from them
MAX_RESAMPLE_STEPS = 1000
#: a grasp file hashed while checking a pack against its source (real grasps: ~0.3 MB)
MAX_GRASP_FILE_BYTES = 512 * 2**20

#: a model bundle: the archive, the sum of its entries' declared (uncompressed) sizes, the
#: entry count and the pickle (haptic train writes ~5 MB in ~60 entries)
MAX_BUNDLE_BYTES = 512 * 2**20
MAX_BUNDLE_ENTRIES = 10_000
MAX_BUNDLE_PICKLE_BYTES = 64 * 2**20
#: what the bundle's index holds besides tensors (the shipped lhf.pt: 2716 values, strings
#: of at most 357 characters, lists of at most 1800 items, 5 levels): a string's characters
#: (names, versions, fingerprints), a list's or table's items (grasp ids), the values in all
#: and how deep they nest; checked right after loading, before anything reads them
MAX_BUNDLE_STR_CHARS = 4096
MAX_BUNDLE_LIST_ITEMS = 1_000_000
MAX_BUNDLE_VALUES = 2_000_000
MAX_BUNDLE_DEPTH = 32
