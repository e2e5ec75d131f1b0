"""Force elements: what fbmm adds to Pinocchio's rigid-body dynamics."""

from fbmm.forces.actuator import Actuator, JointActuator, PointActuator
from fbmm.forces.base import TAGS, ElementWithMemory, ForceElement, TagSpec, urdf_tag
from fbmm.forces.contact import PlaneContact
from fbmm.forces.maxwell import Maxwell
from fbmm.forces.spring_damper import SpringDamper
from fbmm.forces.suspension import LinearSuspension
from fbmm.forces.tyre import Tyre

__all__ = ["Actuator", "ElementWithMemory", "ForceElement", "JointActuator", "LinearSuspension", "Maxwell",
           "PlaneContact", "PointActuator", "SpringDamper", "Tyre", "TAGS", "TagSpec", "urdf_tag"]
