"""The examples a blending model is fitted to, as plain arrays (:class:`ExampleSet`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ddenrich.database import ExampleDatabase
from ddenrich.descriptors import as_positive_float, as_real_array, deformation_length, site_length

from ._coupling import coupling_from_scene
from ._errors import EmptyExampleSetError

__all__ = ["ExampleSet", "DESCRIPTOR_DEFAULTS"]

#: Descriptor settings the runtime needs to recompute descriptors at run time, with the
#: defaults of the scene config's [descriptors] table (acquisition/scene/config.py).
#: Besides the descriptors' (``frame_mode``: "switch" for databases made before the blended
#: frame existed): ``stamp_kind`` ("detail": the stamps hold u_fine - u_coarse;
#: "fine": the fine displacement, from which the run time subtracts the coarse one under
#: the taper), the stamps' ``taper`` fraction, and the ``coupling`` the examples' coarse
#: states were made with (``Coupling.to_dict``; None when unknown).
DESCRIPTOR_DEFAULTS = {"normalization": "quadrature", "cutoff": 5.0, "frame_threshold": 1e-3,
                       "frame_mode": "switch", "stamp_kind": "detail", "taper": 0.2, "coupling": None}


def _order_of(length: int, lengths, name: str, what: str) -> int:
    for order in range(0, 8):
        if lengths(order) == length:
            return order
    raise ValueError(f"{name}: expected a {what} vector length (one of "
                     f"{[lengths(o) for o in range(0 if what == 'site' else 1, 5)]}), got {length}")


@dataclass(frozen=True, eq=False)
class ExampleSet:
    """N examples as arrays: keys (descriptor vectors) and values (stamps).

    Build it with :meth:`from_arrays` (tests, experiments) or :meth:`from_database`.

    Attributes
    ----------
    site : ndarray of shape (N, D_rho)
        Flat site descriptors, each in its example's frame.
    deformation : ndarray of shape (N, D_u)
        Flat deformation descriptors, each in its example's frame.
    stamps : ndarray of shape (N, G, G, 3)
        Detail stamps (local-frame components), zero where ``masks`` is False.
    masks : ndarray of bool, shape (N, G, G)
        Coverage masks.
    stamp_radius : float
        R of every stamp (one grid for all examples).
    keys : tuple of str
        The examples' keys (``"ex0000"``... when built from arrays).
    h : float or None
        Window scale of the descriptors (needed to bind an object, not to fit).
    site_order, deformation_order : int
    descriptor : dict
        normalization, cutoff, frame_threshold of the descriptors (docs/METHOD.md §3-§5).
    skipped : tuple of str
        Keys of 'ok' examples left out because they have no stamp.
    groups : ndarray of int, shape (N,), or None
        The acquisition point of every example (examples of one object solved at one contact
        point share a group; ``0 .. n_groups - 1`` in order of first appearance), what
        leave-one-point-out cross-validation holds out together (``KernelWidths(cv="point")``).
        None: every example is its own point.
    """

    site: np.ndarray
    deformation: np.ndarray
    stamps: np.ndarray
    masks: np.ndarray
    stamp_radius: float
    keys: tuple
    h: float | None = None
    site_order: int = 3
    deformation_order: int = 2
    descriptor: dict = field(default_factory=lambda: dict(DESCRIPTOR_DEFAULTS))
    skipped: tuple = ()
    groups: np.ndarray | None = None

    @property
    def n_groups(self) -> int:
        """The number of acquisition points (N when ``groups`` is None)."""
        if self.groups is None or self.n == 0:
            return self.n
        return int(self.groups.max()) + 1  # ids are 0 .. n_groups - 1

    @property
    def n(self) -> int:
        return int(self.site.shape[0])

    @property
    def resolution(self) -> int:
        return int(self.stamps.shape[1])

    @classmethod
    def from_arrays(cls, site_vectors, deformation_vectors, stamps, masks=None, *, stamp_radius=1.0,
                    keys=None, h=None, site_order=None, deformation_order=None, descriptor=None,
                    groups=None) -> "ExampleSet":
        """Validate arrays into an :class:`ExampleSet`.

        Parameters
        ----------
        site_vectors : array_like of shape (N, D_rho)
        deformation_vectors : array_like of shape (N, D_u)
        stamps : array_like of shape (N, G, G, 3)
        masks : array_like of bool, shape (N, G, G), optional
            Default: every node covered. Stamps are set to 0 where the mask is False.
        stamp_radius : float, default 1
        keys : sequence of str, optional
        h : float, optional
        site_order, deformation_order : int, optional
            Inferred from the vector lengths when not given.
        descriptor : dict, optional
            normalization / cutoff / frame_threshold (defaults of the scene config).
        groups : array_like of shape (N,), optional
            Any labels (ints or strings) of the examples' acquisition points; stored as
            ``0 .. n_groups - 1`` in order of first appearance. Default: one point each.

        Raises
        ------
        EmptyExampleSetError
            N = 0.
        ValueError, TypeError
            Shapes that disagree, non-finite values, wrong dtypes (the argument is named).
        """
        site = as_real_array(site_vectors, "site_vectors", (None, None))
        n = site.shape[0]
        if n == 0:
            raise EmptyExampleSetError("site_vectors: expected at least one example, got 0 rows")
        deformation = as_real_array(deformation_vectors, "deformation_vectors", (n, None))
        for name, a in (("site_vectors", site), ("deformation_vectors", deformation)):
            if a.size and np.abs(a).max() >= 1e100:
                raise ValueError(f"{name}: expected descriptor components of magnitude below 1e100, "
                                 f"got {np.abs(a).max():.3g}")
        st = as_real_array(stamps, "stamps", (n, "G", "G", 3))
        G = st.shape[1]
        if G < 2:
            raise ValueError(f"stamps: expected a grid of at least 2 x 2 nodes, got shape {st.shape}")
        if masks is None:
            mk = np.ones(st.shape[:3], dtype=bool)
        else:
            mk = np.asarray(masks)
            if mk.dtype != bool:
                if mk.dtype.kind not in "iu" or not np.isin(mk, (0, 1)).all():
                    raise TypeError(f"masks: expected a bool array, got dtype {mk.dtype}")
                mk = mk.astype(bool)
            if mk.shape != st.shape[:3]:
                raise ValueError(f"masks: expected an array of shape {st.shape[:3]}, got shape {mk.shape}")
            mk = np.ascontiguousarray(mk)
        st = np.where(mk[..., None], st, 0.0)
        R = as_positive_float(stamp_radius, "stamp_radius")
        if site_order is None:
            site_order = _order_of(site.shape[1], site_length, "site_vectors", "site")
        elif site_length(site_order) != site.shape[1]:
            raise ValueError(f"site_vectors: expected length {site_length(site_order)} for site_order "
                             f"{site_order}, got {site.shape[1]}")
        if deformation_order is None:
            deformation_order = _order_of(deformation.shape[1], deformation_length, "deformation_vectors",
                                          "deformation")
        elif deformation_length(deformation_order) != deformation.shape[1]:
            raise ValueError(f"deformation_vectors: expected length {deformation_length(deformation_order)} "
                             f"for deformation_order {deformation_order}, got {deformation.shape[1]}")
        if keys is None:
            keys = tuple(f"ex{i:04d}" for i in range(n))
        else:
            keys = tuple(str(k) for k in keys)
            if len(keys) != n:
                raise ValueError(f"keys: expected {n} keys, got {len(keys)}")
        if h is not None:
            h = as_positive_float(h, "h")
        desc = dict(DESCRIPTOR_DEFAULTS)
        if descriptor:
            unknown = set(descriptor) - set(desc)
            if unknown:
                raise ValueError(f"descriptor: expected keys among {sorted(desc)}, got {sorted(unknown)}")
            desc.update(descriptor)
        return cls(site, deformation, st, mk, R, keys, h, int(site_order), int(deformation_order), desc,
                   groups=_group_ids(groups, n))

    @classmethod
    def from_database(cls, database, *, object=None, pattern=None) -> "ExampleSet":
        """The usable examples of a database: status "ok" with a stamp, sorted by key.

        Parameters
        ----------
        database : ExampleDatabase or str or os.PathLike
            An open database or the path of one (opened read-only).
        object, pattern : str or sequence of str, optional
            Restrict to these objects / patterns.

        Raises
        ------
        EmptyExampleSetError
            No usable example (the message says how many were failed or had no stamp).
        ValueError
            Examples that do not share one stamp grid, window or descriptor orders.
        """
        if isinstance(database, ExampleDatabase):
            return cls._from_open(database, object, pattern)
        with ExampleDatabase.open(database, "r") as db:
            return cls._from_open(db, object, pattern)

    @classmethod
    def _from_open(cls, db, object, pattern) -> "ExampleSet":
        examples = db.examples(status="ok", pattern=pattern, object=object)
        usable = [e for e in examples if e.stamp is not None and e.deformation is not None]
        skipped = tuple(e.key for e in examples if e.stamp is None or e.deformation is None)
        if not usable:
            n_failed = len(db.select("failed"))
            raise EmptyExampleSetError(
                f"database {str(db.path)!r}: expected at least one usable example (status 'ok' with a "
                f"stamp), got none ({len(db)} stored, {n_failed} failed, {len(skipped)} without a stamp)"
                + ("" if object is None and pattern is None
                   else f" for object={object!r}, pattern={pattern!r}"))
        first = usable[0]
        for e in usable[1:]:
            for attr in ("h", "site_order", "deformation_order", "stamp_radius"):
                if getattr(e, attr) != getattr(first, attr):
                    raise ValueError(f"database {str(db.path)!r}: examples must share one {attr}; "
                                     f"{first.key!r} has {getattr(first, attr)!r}, {e.key!r} has "
                                     f"{getattr(e, attr)!r}")
            if e.stamp.shape != first.stamp.shape:
                raise ValueError(f"database {str(db.path)!r}: examples must share one stamp grid; "
                                 f"{first.key!r} has shape {first.stamp.shape}, {e.key!r} has "
                                 f"{e.stamp.shape}")
        scene = db.scene or {}
        section = scene.get("descriptors", {}) if isinstance(scene, dict) else {}
        desc = {k: section[k] for k in DESCRIPTOR_DEFAULTS if k in section}
        stamp = scene.get("stamp", {}) if isinstance(scene, dict) else {}
        if "kind" in stamp:
            desc["stamp_kind"] = stamp["kind"]
        if "taper" in stamp:
            desc["taper"] = float(stamp["taper"])
        desc["coupling"] = coupling_from_scene(scene)
        out = cls.from_arrays(
            np.stack([e.site for e in usable]), np.stack([e.deformation for e in usable]),
            np.stack([e.stamp for e in usable]), np.stack([e.mask for e in usable]),
            stamp_radius=first.stamp_radius, keys=[e.key for e in usable], h=first.h,
            site_order=first.site_order, deformation_order=first.deformation_order, descriptor=desc,
            groups=[(e.object, *np.asarray(e.contact_point, dtype=np.float64).tolist()) for e in usable])
        return cls(out.site, out.deformation, out.stamps, out.masks, out.stamp_radius, out.keys, out.h,
                   out.site_order, out.deformation_order, out.descriptor, skipped, out.groups)

    def subset(self, index) -> "ExampleSet":
        """The examples ``index`` (an integer array or a boolean mask) as a new set."""
        idx = np.arange(self.n)[index]
        return ExampleSet(self.site[idx], self.deformation[idx], self.stamps[idx], self.masks[idx],
                          self.stamp_radius, tuple(self.keys[i] for i in idx), self.h, self.site_order,
                          self.deformation_order, dict(self.descriptor), self.skipped,
                          None if self.groups is None else _group_ids(self.groups[idx], idx.size))


def _group_ids(labels, n: int) -> np.ndarray | None:
    """``0 .. n_groups - 1`` for the labels of n examples, in order of first appearance
    (None for None). Labels are any hashable values (tuples of an object name and a point)."""
    if labels is None:
        return None
    labels = list(labels.tolist() if isinstance(labels, np.ndarray) else labels)
    if len(labels) != n:
        raise ValueError(f"groups: expected {n} labels, got {len(labels)}")
    ids: dict = {}
    out = np.empty(n, dtype=np.int64)
    for i, label in enumerate(labels):
        key = tuple(label) if isinstance(label, list) else label
        out[i] = ids.setdefault(key, len(ids))
    out.setflags(write=False)
    return out
