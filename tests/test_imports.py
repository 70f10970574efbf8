import pkgutil
import subprocess
import sys

import jaxnae


def test_no_flax_or_optax_after_importing_every_module():
    names = [m.name for m in pkgutil.iter_modules(jaxnae.__path__, "jaxnae.")]
    code = ("import sys, importlib\n"
            f"for n in {names!r}: importlib.import_module(n)\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('flax', 'optax', 'torch')]\n"
            "print(len(sys.modules)); assert not bad, bad\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert len(names) >= 12
