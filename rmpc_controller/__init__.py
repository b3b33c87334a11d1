"""rmpc_controller: robust MPC with a primal-dual neural network for a differential-drive base."""

__version__ = '0.1.0'
