"""Modal dialogs of the GCS; each dismisses with its result (None = cancelled)."""

from gcs.dialogs.confirm import ConfirmDialog
from gcs.dialogs.fields import GotoDialog, NumberDialog, NumberField, SpacingDialog
from gcs.dialogs.formation import FormationDialog
from gcs.dialogs.kill import KILL_WORD, KillDialog
from gcs.dialogs.params import ParamsDialog
from gcs.dialogs.vehicles import VehicleSelectDialog

__all__ = [
    "KILL_WORD",
    "ConfirmDialog",
    "FormationDialog",
    "GotoDialog",
    "KillDialog",
    "NumberDialog",
    "NumberField",
    "ParamsDialog",
    "SpacingDialog",
    "VehicleSelectDialog",
]
