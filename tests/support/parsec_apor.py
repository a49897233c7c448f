"""`apor` trusting a stand-in PARSEC checkout (the fixture of parsec_checkout.py):

    python tests/support/parsec_apor.py PINS_FROM apor-args...

runs `apor apor-args...` with apor.parsec.source.PINNED holding the sha256 of the files in the
folder PINS_FROM instead of PARSEC's own, so a test's `apor` subprocess reads the fixture's texts
through the very code a user's run goes through (which checkout it reads is up to --parsec,
APOR_PARSEC_DIR and the config, as always). Everything else is apor as installed.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/, for `support`

import apor.parsec.source as source  # noqa: E402
from apor.cli import main  # noqa: E402
from support.parsec_checkout import pins_of  # noqa: E402

if __name__ == "__main__":  # not in a worker process that imports this file as its main module
    source.PINNED = pins_of(Path(sys.argv[1]))
    sys.argv = ["apor", *sys.argv[2:]]
    main()
