"""Vehicle plant of the launch HIL bench: the pure physics of [P19] (Pisaturo & Senatore 2019).

Driveline eqs (1)-(3) (:mod:`.driveline`), clutch torque eq (4) (:mod:`.clutch`), clutch
thermal model eq (5) (:mod:`.thermal`), parameters (:mod:`.params`, ``data/vehicle.toml``)
and the stepped model (:mod:`.model`). No bus, no I/O besides the parameter file.
"""
from .model import PlantInputs, PlantOutputs, VehiclePlant
from .params import PlantParams, load_plant_params

__all__ = ["VehiclePlant", "PlantInputs", "PlantOutputs", "PlantParams", "load_plant_params"]
