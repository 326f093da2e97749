"""The run-time API a simulator uses: load a fitted model, bind an object, enrich frames.

    enricher = Enricher.load("runs/pillow/pillow.h5")
    bound = enricher.bind(points, volumes, surface_points, surface_normals, surface_triangles)
    for each frame:
        result = bound.enrich(contact_point, displacement)     # coarse displacement (M, 3)
        enriched_surface = surface_points + displacement_at_surface + result.offsets

This module holds :class:`Enricher`: the fitted model loaded from a database, its
properties, the weights and the blended stamp of a query, and :meth:`Enricher.bind`. The
bound object and the per-frame path (projection of the contact, descriptors, frame, stamp
offsets, the tool) are :mod:`ddenrich.runtime._bound`.
"""

from __future__ import annotations

import os

import numpy as np

from ddenrich.database import ExampleDatabase

from ._bound import BoundEnricher
from ._coupling import Coupling
from ._errors import NotFittedError, StaleModelError
from ._examples import ExampleSet
from ._model import BlendModel

__all__ = ["Enricher"]


class Enricher:
    """A fitted blending model, ready to weigh descriptors and to bind objects.

    Parameters
    ----------
    model : BlendModel
        Usually from :meth:`load` (a database fitted by ``ddenrich fit``) or
        ``KernelWidths().fit(...).model_``.
    """

    def __init__(self, model: BlendModel):
        if not isinstance(model, BlendModel):
            raise TypeError(f"model: expected a BlendModel, got {type(model).__name__}")
        self.model = model

    # ------------------------------------------------------------------ construction

    @classmethod
    def load(cls, path, *, allow_stale: bool = False) -> "Enricher":
        """Read the fitted model from an example database.

        Parameters
        ----------
        path : str or os.PathLike
            The scene's HDF5 database (opened read-only).
        allow_stale : bool, default False
            Accept a model fitted to another set of 'ok' examples than the database holds now.

        Raises
        ------
        FileNotFoundError, ddenrich.database.DatabaseError
            No such file / not a database.
        NotFittedError
            The database has no model (run ``ddenrich fit``).
        StaleModelError
            Examples were added or removed after the fit (and not ``allow_stale``).
        """
        with ExampleDatabase.open(os.fspath(path), "r") as db:
            stored = db.read_model()
            if stored is None:
                raise NotFittedError(f"path: database {os.fspath(path)!r} holds no fitted model; "
                                     f"run `ddenrich fit {os.fspath(path)}` (or KernelWidths().fit) first")
            info = db.model_info() or {}
            if info.get("stale") and not allow_stale:
                raise StaleModelError(f"path: the model in {os.fspath(path)!r} was fitted to "
                                      f"{info.get('n_examples')} 'ok' examples, but the examples have "
                                      "changed since; rerun `ddenrich fit` (or pass allow_stale=True)")
        arrays, attrs = stored
        return cls(BlendModel.from_arrays(arrays, attrs, where=f"{os.fspath(path)}: /model"))

    @classmethod
    def from_examples(cls, examples: ExampleSet, sigma_rho: float, sigma_u: float, **kwargs) -> "Enricher":
        """A model folded for fixed widths (``BlendModel.fit`` keywords), without fitting them."""
        return cls(BlendModel.fit(examples, sigma_rho, sigma_u, **kwargs))

    # ------------------------------------------------------------------ properties

    @property
    def n_examples(self) -> int:
        return self.model.n

    @property
    def sigma_rho(self) -> float:
        return self.model.sigma_rho

    @property
    def sigma_u(self) -> float:
        return self.model.sigma_u

    @property
    def blend(self) -> str:
        return self.model.blend

    @property
    def metric(self) -> str:
        return self.model.metric

    @property
    def example_keys(self) -> tuple:
        return self.model.example_keys

    @property
    def stamp_radius(self) -> float:
        return self.model.stamp_radius

    @property
    def resolution(self) -> int:
        return self.model.resolution

    @property
    def stamp_kind(self) -> str:
        """"detail" (stamps hold u_fine - u_coarse) or "fine" (the fine displacement)."""
        return str(self.model.descriptor.get("stamp_kind", "detail"))

    @property
    def coupling(self) -> Coupling | None:
        """The coarse coupling the examples were made with (:class:`~ddenrich.runtime.Coupling`).

        A simulator imposes ``coupling.constraints(contact_point, tool_motion, surface)``
        on its coarse model so that its coarse state is built the way the examples' were
        (docs/METHOD.md §9). None when the database does not record it (the "patch" rule
        of the acquisition has no run-time counterpart).
        """
        data = self.model.descriptor.get("coupling")
        return Coupling.from_dict(data) if data else None

    def __repr__(self) -> str:
        m = self.model
        return (f"Enricher(n_examples={m.n}, blend={m.blend!r}, metric={m.metric!r}, kernel={m.kernel!r}, "
                f"sigma_rho={m.sigma_rho:g}, sigma_u={m.sigma_u:g}, top_k={m.top_k}, stamp "
                f"{m.resolution}x{m.resolution} R={m.stamp_radius:g})")

    # ------------------------------------------------------------------ queries

    def weights(self, site, deformation) -> np.ndarray:
        """The blend weights of a query against the N examples.

        Parameters
        ----------
        site : SiteDescriptor or array_like of shape (D_rho,) or (K, D_rho)
            The query's site descriptor *written in the query's stamping frame B*.
        deformation : DeformationDescriptor or array_like of shape (D_u,) or (K, D_u)
            The query's deformation descriptor, in the same frame.

        Returns
        -------
        ndarray of shape (N,) or (K, N)
            ``beta`` with blended stamp ``Psi = sum_j beta_j C_j`` (over the top_k largest):

            - blend "rbf": the Gaussian kernel weights
              ``w_j = exp(-d_rho^2 / (2 sigma_rho^2) - d_k^2 / (2 sigma_u^2))`` in [0, 1]
              (d_k: the kernel's deformation distance, sqrt(2 d_u) for the default chordal
              kernel, d_u for ``kernel="paper"``, eq. 15),
              which multiply the folded coefficient stamps ``C = (Phi + lambda I)^-1 Psi``
              (not the example stamps; see :meth:`interpolating_weights` for those).
            - blend "shepard": the normalised weights ``w_j / sum w`` (log-sum-exp, sum 1),
              which multiply the example stamps.

            Always finite; O(N (D_rho + D_u)).

        Raises
        ------
        ValueError, TypeError
            Wrong length, NaN, or a non-real dtype (the argument is named).
        """
        return self.model.query_weights(site, deformation)

    def interpolating_weights(self, site, deformation) -> np.ndarray:
        """The weights on the example stamps: ``Psi = sum_i w~_i Psi_i``, shape (N,) or (K, N).

        rbf: ``w~ = (Phi + lambda I)^-1 w`` (eq. 16's interpolating weights; O(N^2) per
        query, the inverse is formed on the first call). shepard: as :meth:`weights`.
        """
        s, d = self.model.check_query(site, deformation)
        return self.model.interpolating_weights(s, d)

    def stamp(self, site, deformation) -> tuple[np.ndarray, np.ndarray]:
        """The blended stamp of one query (top_k largest weights), and its coverage.

        Returns
        -------
        stamp : ndarray of shape (G, G, 3)
            Local-frame components on the stamp grid (``stamp_coordinates(R, G)``), times the
            model's load scale (:meth:`BlendModel.load_scale`).
        coverage : ndarray of shape (G, G), values in [0, 1]
            The weighted share of the contributing examples that cover each node
            (``sample_stamp(stamp, R, coords, mask=coverage)`` is the run-time lookup).
        """
        s, d = self.model.check_query(site, deformation)
        if s.ndim != 1:
            raise ValueError(f"site: expected one query of shape ({self.model.site_dim},), got shape "
                             f"{s.shape}")
        beta, scale = self.model.scaled_weights(s, d)
        stamp, coverage = self.model.blend_stamp(beta)
        return stamp * scale, coverage

    # ------------------------------------------------------------------ binding

    def bind(self, points, volumes, surface_points, surface_normals, surface_triangles=None, *,
             density=None, rotation: str = "mls", fast: bool = True,
             coherent: bool = True) -> "BoundEnricher":
        """Precompute what does not change from frame to frame for one object.

        The object may differ from the one the examples were acquired on (transfer).

        Parameters
        ----------
        points : array_like of shape (M, 3)
            Rest positions of the coarse simulation's quadrature points (the points the
            displacement of :meth:`BoundEnricher.enrich` is given at), e.g. the mesh nodes.
        volumes : array_like of shape (M,)
            Their quadrature volumes (``ddenrich.descriptors.mesh_quadrature``).
        surface_points : array_like of shape (S, 3)
            Rest positions of the surface vertices that get offsets.
        surface_normals : array_like of shape (S, 3)
            Outward vertex normals (normalised here).
        surface_triangles : array_like of int, shape (T, 3), optional
            Triangles into 0..S-1. With them contacts are projected onto the surface and
            descriptors interpolated (continuous); without, the nearest vertex's are used.
        density : array_like of shape (M,), optional
            Material density of the site descriptor (default 1).
        rotation : {"mls", "none"}, default "mls"
            ``e = R_p B Psi`` or the paper's ``e = B Psi`` (step 4 of the docstring of
            :mod:`ddenrich.runtime._bound`).
        fast : bool, default True
            Per frame, prepare the deformation window at the contact
            (``ddenrich.descriptors.prepare_window``) and apply the frame rules and eq. (18)
            to flat vectors (``stamping_frame_from_vectors``, ``rotate_flat``); False calls
            the batch functions (``deformation_descriptor``, ``stamping_frame``,
            ``in_frame``) instead: the same arithmetic with their per-call overheads
            (neighbour search, dataclasses; a few times slower). Both warn alike for
            degenerate windows and inverted states.
        coherent : bool, default True
            With a model of frame mode "blend": where no frame rule is confident (a press
            on a flat face: its anisotropy is mesh noise), each contact keeps the previous
            frame's b_x instead of the fixed reference axis, so the frame does not turn
            from frame to frame (:meth:`BoundEnricher.reset` forgets it). Contact i of a
            call follows contact i of the previous call when it moved less than the window
            h; farther, it starts afresh.

        Returns
        -------
        BoundEnricher

        Raises
        ------
        ValueError, TypeError
            Wrong shapes, NaN, non-real dtypes; volumes whose sum is not > 0, an empty
            ``surface_triangles`` (pass None instead), surface vertices without material
            within the window's cutoff (:mod:`ddenrich.runtime._bound_checks`).
        """
        return BoundEnricher(self, points, volumes, surface_points, surface_normals, surface_triangles,
                             density=density, rotation=rotation, fast=fast, coherent=coherent)

