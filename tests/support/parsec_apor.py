"""`apor` trusting the PARSEC checkout in APOR_PARSEC_DIR (the fixture of parsec_checkout.py):

    APOR_PARSEC_DIR=<fixture copy> python tests/support/parsec_apor.py apor-args...

runs `apor apor-args...` with apor.parsec.source.PINNED holding the sha256 of that folder's files
instead of PARSEC's own (APOR_PARSEC_DIR unset: PARSEC's own), so a test's `apor` subprocess reads the fixture's texts through the
very code a user's run goes through. Everything else is apor as installed.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/, for `support`

import apor.parsec.source as source  # noqa: E402
from apor.cli import main  # noqa: E402
from support.parsec_checkout import pins_of  # noqa: E402

if __name__ == "__main__":  # not in a worker process that imports this file as its main module
    if os.environ.get(source.ENV_VAR):
        source.PINNED = pins_of(Path(os.environ[source.ENV_VAR]))
    sys.argv = ["apor", *sys.argv[1:]]
    main()
