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
