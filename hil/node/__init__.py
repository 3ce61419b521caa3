"""The platform node: the motion controller at the far end of the CAN bus that guards the legs."""
