"""avo_ismc: AVO guidance with integral sliding mode control for fully actuated multirotors."""

__version__ = '0.1.0'
