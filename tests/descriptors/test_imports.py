"""The light subpackages import without the heavy stack (docs/ARCHITECTURE.md §2)."""

import subprocess
import sys
import textwrap

BLOCKED = ("dolfinx", "gmsh", "sklearn", "petsc4py")


def run_blocked(body):
    code = textwrap.dedent(
        f"""
        import sys

        class Blocker:
            '''Refuses the heavy packages, as if they were not installed.'''
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in {BLOCKED!r}:
                    raise ImportError(f"blocked for this test: {{name}}")
                return None

        sys.meta_path.insert(0, Blocker())
        for name in list(sys.modules):
            if name.split(".")[0] in {BLOCKED!r}:
                del sys.modules[name]
        """
    ) + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_descriptors_and_runtime_import_without_dolfinx_gmsh_sklearn_petsc4py():
    result = run_blocked(
        f"""
        for name in {BLOCKED!r}:
            try:
                __import__(name)
            except ImportError:
                pass
            else:
                raise SystemExit(f"the blocker did not block {{name}}")
        import ddenrich.descriptors
        import ddenrich.descriptors.synthetic
        import ddenrich.runtime
        loaded = sorted(n for n in sys.modules if n.split(".")[0] in {BLOCKED!r})
        assert not loaded, loaded
        print("ok")
        """
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("ok")


def test_descriptors_import_numpy_only():
    result = run_blocked(
        """
        import ddenrich.descriptors, ddenrich.descriptors.synthetic
        third_party = {n.split(".")[0] for n in sys.modules} - set(sys.stdlib_module_names)
        third_party = {n for n in third_party if not n.startswith(("__editable__", "_distutils_hack"))}
        third_party -= {"sitecustomize"}  # Python's start-up hook (make test-fast's guard, tests/fast_guard)
        third_party -= {"ddenrich", "numpy", "__main__"}
        assert not third_party, sorted(third_party)
        print("ok")
        """
    )
    assert result.returncode == 0, result.stderr
