"""Pipeline stages (see :mod:`navscope.pipeline` for the stage interface), in run order."""

from navscope.stages.acquisition import AcquisitionStage
from navscope.stages.aiding import AidingStage
from navscope.stages.attitude import AttitudeStage
from navscope.stages.attitude_metrics import AttitudeMetricsStage
from navscope.stages.baro import BaroStage
from navscope.stages.basic import GpsStage, SensorsStage, TruthStage
from navscope.stages.hybrid import HybridStage
from navscope.stages.ins_static import InsStaticStage
from navscope.stages.live_hybrid import LiveHybridStage
from navscope.stages.pns import PnsStage
from navscope.stages.pns_metrics import PnsMetricsStage
from navscope.stages.receiver import ReceiverStage
from navscope.stages.spp import SppStage
from navscope.stages.vehicle import VehicleStage

# SPP runs before the attitude filter: its first position gives the magnetic reference (WMM)
# when the receiver reports no fix of its own (a cold start or an early outage)
ALL = [SensorsStage, GpsStage, TruthStage, BaroStage, SppStage, AttitudeStage,
       AttitudeMetricsStage, ReceiverStage, PnsStage, PnsMetricsStage, AidingStage, HybridStage,
       VehicleStage, InsStaticStage, LiveHybridStage, AcquisitionStage]
