"""feedd: the control daemon of an assistive feeding and drinking robot arm."""

__version__ = "0.1.0"
