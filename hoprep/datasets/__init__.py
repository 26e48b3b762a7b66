"""Dataset readers: one adapter per dataset behind one interface, yielding :class:`Record`.

>>> from hoprep.datasets import open_dataset                      # doctest: +SKIP
>>> ds = open_dataset("obman", "data/obman", "test")              # doctest: +SKIP
>>> for record in ds.iter_records():                              # doctest: +SKIP
...     record.hand_verts, record.obj_verts                       # camera frame, metres
>>> ds.failures                                                   # doctest: +SKIP
{"00000042": "data/obman/test/meta/00000042.pkl: not a readable pickle (...)"}

Adapters: :mod:`hoprep.datasets.obman`, :mod:`hoprep.datasets.dexycb` (registered by name;
adding a dataset is one new module with a ``@register``-ed :class:`Dataset` subclass).
Ground-truth export: :mod:`hoprep.datasets.export`. Conventions: docs/readers.md.
"""

from hoprep.datasets.base import (
    Dataset,
    SampleSkipped,
    available,
    open_dataset,
    register,
)
from hoprep.datasets.record import Record

__all__ = ["Dataset", "Record", "SampleSkipped", "available", "open_dataset", "register"]
