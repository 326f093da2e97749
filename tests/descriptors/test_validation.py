"""The one validation module (descriptors/_validation.py): one argument order, one message
style, the error classes a caller chooses; the shared names the other layers import."""

from __future__ import annotations

import ast
import itertools
from pathlib import Path

import numpy as np
import pytest

import ddenrich.database as database
import ddenrich.descriptors as descriptors
from ddenrich.database import RecordError
from ddenrich.descriptors import _validation as V
from ddenrich.runtime import _examples, _model

ROOT = Path(__file__).resolve().parents[2]
CHECKS = {name for name in V.__all__ if name.startswith(("as_", "check_"))}


def test_every_call_passes_the_value_first():
    """No call of a check in descriptors/, database/ or runtime/ passes a string literal as
    its first argument (the name comes second)."""
    bad = []
    for folder in ("descriptors", "database", "runtime"):
        for path in sorted((ROOT / folder).glob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if (isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr",
                                                                                    None)) in CHECKS):
                    first = node.args[0] if node.args else None
                    if isinstance(first, ast.Constant) and isinstance(first.value, str):
                        bad.append(f"{path.name}:{node.lineno}")
    assert not bad, bad


def test_messages_name_the_argument_the_expectation_and_the_value():
    with pytest.raises(ValueError, match=r"^x: expected an array of shape \(N, 3\), got shape \(4, 2\)$"):
        V.as_real_array(np.zeros((4, 2)), "x", (None, 3))
    a = np.zeros((3, 3))
    a[2, 1] = np.inf
    with pytest.raises(ValueError,
                       match=r"^x: expected finite values, got 1 NaN or infinite entry \(first inf at x\[2, "
                             r"1\]\)$"):
        V.as_real_array(a, "x", (None, 3))
    with pytest.raises(TypeError, match=r"^x: expected a real numeric array, got list"):
        V.as_real_array([[1.0, 2.0], [3.0]], "x", (None, 2))  # ragged: not numpy's own error
    with pytest.raises(TypeError, match=r"^x: expected a real numeric array, got dtype bool"):
        V.as_real_array(np.ones(3, bool), "x", (3,))
    with pytest.raises(ValueError, match=r"^k: expected an integer >= 1, got 0$"):
        V.as_integer(0, "k", minimum=1)
    with pytest.raises(ValueError, match=r"^m: expected one of 'a', 'b', got 'c'$"):
        V.as_choice("c", "m", ("a", "b"))
    with pytest.raises(ValueError, match=r"^h: expected a finite number > 0, got -1.0$"):
        V.as_positive_float(-1.0, "h")
    with pytest.raises(TypeError, match=r"^h: expected a real number, got True \(bool\)$"):
        V.as_positive_float(True, "h")
    assert V.as_positive_float(np.array(0.5), "h") == 0.5 and V.as_positive_float(np.inf, "c",
                                                                                  allow_inf=True) == np.inf


def test_the_caller_chooses_the_error_classes():
    with pytest.raises(RecordError, match="expected an array of shape"):
        V.as_real_array(np.zeros(2), "site", (3,), error=RecordError, type_error=RecordError)
    with pytest.raises(RecordError, match="expected a real numeric array"):
        V.as_real_array(np.zeros(3, complex), "site", (3,), error=RecordError, type_error=RecordError)
    with pytest.raises(ValueError, match=r"with no empty axis, got shape \(0, 3\)"):
        V.as_real_array(np.zeros((0, 3)), "points", (None, 3), nonempty=True)
    V.as_real_array(np.zeros((0, 3)), "points", (None, 3))  # empty allowed unless nonempty


def test_named_lengths_must_agree():
    V.as_real_array(np.zeros((2, 5, 5, 3)), "stamps", (2, "G", "G", 3))
    with pytest.raises(ValueError, match=r"stamps: expected an array of shape \(2, G, G, 3\)"):
        V.as_real_array(np.zeros((2, 5, 4, 3)), "stamps", (2, "G", "G", 3))


def test_index_and_bool_arrays():
    np.testing.assert_array_equal(V.as_index_array([[0, 2, 1]], "tri", (None, 3), low=0, high=3), [[0, 2, 1]])
    with pytest.raises(ValueError, match=r"tri: expected indices < 3, got 3"):
        V.as_index_array([[0, 1, 3]], "tri", (None, 3), low=0, high=3)
    with pytest.raises(TypeError,
                       match=r"tri: expected an integer array of shape \(N, 3\), got dtype float64"):
        V.as_index_array(np.zeros((1, 3)), "tri", (None, 3))
    with pytest.raises(TypeError, match=r"mask: expected a bool array, got dtype int64"):
        V.as_bool_array(np.ones((2, 2), np.int64), "mask", (2, 2))


def test_the_vector_lengths_count_the_tensor_components():
    """D_rho = number of index tuples of ranks 0..N, D_u = 3 x those of ranks 1..N."""
    for n in range(6):
        components = [len(list(itertools.product(range(3), repeat=r))) for r in range(n + 1)]
        assert descriptors.site_length(n) == sum(components)
        assert descriptors.deformation_length(n) == 3 * sum(components[1:])
        site = descriptors.SiteDescriptor.from_vector(np.zeros(descriptors.site_length(n)), n, 1.0)
        assert site.vector.shape == (descriptors.site_length(n),)


def test_the_other_layers_import_the_shared_names():
    assert database.FRAME_RULES is descriptors.FRAME_RULES
    assert database.site_vector_length is descriptors.site_length
    assert database.deformation_vector_length is descriptors.deformation_length
    assert _examples.site_length is descriptors.site_length
    assert _examples.deformation_length is descriptors.deformation_length
    assert descriptors.as_real_array is V.as_real_array
    assert descriptors.as_positive_float is V.as_positive_float
    assert _model.as_real_array is V.as_real_array and _model.as_positive_float is V.as_positive_float
