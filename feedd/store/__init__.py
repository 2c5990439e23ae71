"""The meal log (SQLite, crash-safe): what was eaten, how, and what went wrong; settings profiles."""

from feedd.store.ingest import INTERRUPTED_CODE, MalformedEvent
from feedd.store.meal_log import MEAL_LOG_FILE, STORED_KINDS, MealLog
from feedd.store.records import (
    BiteRecord,
    CommandRecord,
    EventRecord,
    FaultRecord,
    Meal,
    MealStatus,
    MealSummary,
    Profile,
    ResultRecord,
    ResumableMeal,
    ScoopRecord,
)
from feedd.store.schema import SCHEMA_VERSION

__all__ = [
    "INTERRUPTED_CODE",
    "MEAL_LOG_FILE",
    "SCHEMA_VERSION",
    "STORED_KINDS",
    "BiteRecord",
    "CommandRecord",
    "EventRecord",
    "FaultRecord",
    "MalformedEvent",
    "Meal",
    "MealLog",
    "MealStatus",
    "MealSummary",
    "Profile",
    "ResultRecord",
    "ResumableMeal",
    "ScoopRecord",
]
