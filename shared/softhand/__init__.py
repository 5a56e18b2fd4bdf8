"""softhand: the common library of the force-controlled soft hand (contract, config, bus, models, control)."""

__version__ = "0.1.0"
