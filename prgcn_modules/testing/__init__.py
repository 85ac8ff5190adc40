"""prgcn_modules.testing: helpers for the tests of this library and of its plugins.

- :func:`assert_module_contract`: the module contract (forward, gradients, state_dict,
  float64, batch independence, export) in one call.
"""

from .contract import CONTRACT_CHECKS, ContractReport, assert_module_contract

__all__ = ["CONTRACT_CHECKS", "ContractReport", "assert_module_contract"]
