"""navscope: record, replay, estimate and visually explore low-cost GNSS/INS navigation data."""

__version__ = "0.1.0"
APP_ID = "navscope"
