"""Pipeline stages (see :mod:`navscope.pipeline` for the stage interface), in run order."""

from navscope.stages.acquisition import AcquisitionStage
from navscope.stages.aiding import AidingStage
from navscope.stages.attitude import AttitudeStage
from navscope.stages.attitude_metrics import AttitudeMetricsStage
from navscope.stages.baro import BaroStage
from navscope.stages.basic import GpsStage, SensorsStage, TruthStage
from navscope.stages.hybrid import HybridStage
from navscope.stages.pns import PnsStage
from navscope.stages.pns_metrics import PnsMetricsStage
from navscope.stages.receiver import ReceiverStage
from navscope.stages.spp import SppStage
from navscope.stages.vehicle import VehicleStage

ALL = [SensorsStage, GpsStage, TruthStage, AttitudeStage, AttitudeMetricsStage, BaroStage,
       SppStage, ReceiverStage, PnsStage, PnsMetricsStage, AidingStage, HybridStage, VehicleStage,
       AcquisitionStage]
