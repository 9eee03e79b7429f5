"""Training, evaluation, prediction, rendering and the demo: the ``sgn`` subcommands.

Importing this package (which every engine subcommand does before torch loads) makes
idle OpenMP threads sleep instead of spin (``OMP_WAIT_POLICY=PASSIVE``, unless the
user set a policy). On a small or shared CPU, spinning threads of one process steal
the cores the others need: an sgn_tiny training step measured 4x slower with the
default policy on a busy 2-core machine, and the same speed on an idle one.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
