"""palletrack: ICP pallet tracking and unloading control for forklifts on inclined surfaces."""

__version__ = "0.1.0"
