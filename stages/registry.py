"""The pipeline's stages: importing this module registers every stage.

The engine imports the module named by ``[mfm] registry`` in params.toml (this one). Each
domain's stage declarations live in their own module, imported below, so editing one domain's
code never changes another domain's code hash.
"""

import stages.dlo.sim.record  # noqa: F401
import stages.dlo.steps.analysis  # noqa: F401
import stages.dlo.steps.gain_trial  # noqa: F401
import stages.dlo.steps.stability  # noqa: F401
import stages.report.build  # noqa: F401
import stages.tactile.sim.press_record  # noqa: F401
import stages.tactile.sim.record  # noqa: F401
import stages.tactile.steps.baseline  # noqa: F401
import stages.tactile.steps.cnn  # noqa: F401
import stages.tactile.steps.evaluate  # noqa: F401
import stages.tactile.steps.force_benchmark  # noqa: F401
import stages.tactile.steps.force_retrain  # noqa: F401
import stages.tactile.steps.hmm  # noqa: F401
import stages.tactile.steps.hmm_features  # noqa: F401
import stages.tactile.steps.images  # noqa: F401
import stages.tactile.steps.labels  # noqa: F401
import stages.tactile.steps.linear  # noqa: F401
import stages.tactile.steps.mve  # noqa: F401
import stages.tactile.steps.presses  # noqa: F401
import stages.tactile.steps.trials  # noqa: F401
import stages.tactile.steps.undersample  # noqa: F401
