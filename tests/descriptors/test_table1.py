"""Table 1 of the paper rebuilt from the eight synthetic deformation modes (docs/METHOD.md §12.2)."""

import numpy as np
import pytest

from ddenrich.descriptors.synthetic import TABLE1_MODES, deformation_mode_table


@pytest.fixture(scope="module")
def table():
    return deformation_mode_table()


def test_table_is_symmetric_with_zero_diagonal(table):
    D = table.distances
    assert D.shape == (8, 8)
    np.testing.assert_allclose(D, D.T, atol=1e-14)
    np.testing.assert_allclose(np.diag(D), 0.0, atol=1e-12)
    assert np.all(np.isfinite(D)) and np.all(D >= 0) and np.all(D <= 2)


def test_dented_equals_dented_rotated(table):
    i, j = TABLE1_MODES.index("dented"), TABLE1_MODES.index("dented rotated")
    assert table.distances[i, j] < 1e-6
    np.testing.assert_allclose(table.distances[i], table.distances[j], atol=1e-5)
    # the rotated dent found its frame from the deformation (the site is isotropic)
    assert table.rules[i] == table.rules[j] == "deformation"


def test_bent_up_against_bent_down_is_the_largest_entry(table):
    i, j = TABLE1_MODES.index("bent up"), TABLE1_MODES.index("bent down")
    D = table.distances
    assert D[i, j] == pytest.approx(2.0, abs=1e-9)  # opposite fields
    others = np.delete(D.ravel(), [i * 8 + j, j * 8 + i])
    assert D[i, j] > others.max() + 0.1


def test_rest_state_is_at_the_defined_limit_from_every_mode(table):
    D = table.distances
    assert table.norms[0] == 0.0
    np.testing.assert_array_equal(D[0, 1:], 1.0)
    assert np.all(table.norms[1:] > 1e-4)


def test_print_table_scaled_like_the_paper(table):
    """The paper's entries look like 4 d_u (opposite fields: 8.0); printed for the report."""
    print("\nTable 1, 4 * d_u (metric ncc):\n" + table.format(scale=4.0, digits=1))
    print("frame rules:", dict(zip(TABLE1_MODES, table.rules)))
    assert "bent up" in table.format()
