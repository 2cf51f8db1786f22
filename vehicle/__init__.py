"""latstab.vehicle: parameters, tires, linear models, discretization, plant.

numpy/scipy only; imports neither Pyomo nor CasADi.
"""
from .derived import (MIN_SPEED, check_speed, checkpoint_steer, desired_yaw_rate, friction_circle_torque, normal_loads,
                      rear_slip, rollover_coefficients, rollover_index, slip_angles, slip_ratios,
                      wheel_speed_bounds, yaw_rate_bound)
from .discretize import DiscreteModel, discretize
from .geometry import ACTUATORS, WHEELS
from .models import (LinearModel, OperatingPoint, linear_model, model_state, operating_point,
                     straight_operating_point)
from .params import GRAVITY, VehicleFileError, VehicleParams, load_vehicle, shipped_vehicles
from .plant import Environment, Plant, plant_states
from .tires import DugoffTire, LinearTire, PacejkaTire, make_tire

__all__ = [name for name in dir() if not name.startswith("_")]
