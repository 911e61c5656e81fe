"""Runner of the firmware's own tests, on MicroPython (the VM of tests/run_mp.mjs) and on CPython.

    python3 firmware/tests/run.py [VECTORS_JSON]      (CPython)
    node firmware/tests/run_mp.mjs                     (MicroPython 1.27, WebAssembly)

Every ``test_*`` function of the modules in :data:`MODULES` runs; a line per
test ("ok NAME" / "FAIL NAME: ..."), then "N passed, M failed" (the pytest
driver in tests/cores/test_firmware_mp.py reads it).
"""

import sys

MODULES = ('test_protocol', 'test_core', 'test_crsf', 'test_drivers')
VECTORS = ['docs/protocol-vectors.json']


def main(vectors=None):
    if vectors:
        VECTORS[0] = vectors
    passed = 0
    failed = 0
    for name in MODULES:
        mod = __import__(name)
        for attr in sorted(dir(mod)):
            if not attr.startswith('test_'):
                continue
            fn = getattr(mod, attr)
            try:
                fn()
            except Exception as exc:  # report and go on: every test runs
                failed += 1
                print('FAIL %s.%s: %s %s' % (name, attr, type(exc).__name__, exc))
                if hasattr(sys, 'print_exception'):
                    sys.print_exception(exc)
                else:
                    import traceback
                    traceback.print_exc()
            else:
                passed += 1
                print('ok %s.%s' % (name, attr))
    impl = sys.implementation.name
    print('%s: %d passed, %d failed' % (impl, passed, failed))
    return failed


if __name__ == '__main__':
    here = __file__.rsplit('/', 1)[0] if '/' in __file__ else '.'
    root = here + '/..'
    sys.path.insert(0, root)
    sys.path.insert(0, here + '/fakes')
    sys.path.insert(0, here)
    import run as _run     # the module the tests import (not __main__)
    sys.exit(1 if _run.main(sys.argv[1] if len(sys.argv) > 1 else here + '/../../docs/protocol-vectors.json') else 0)
