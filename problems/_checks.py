"""The problem modules' validators: :mod:`aippms_opt.checks` (one set for the whole library)."""

from aippms_opt.checks import check_cell, check_float, check_int, check_point, frozen_array

__all__ = ["check_int", "check_float", "check_point", "check_cell", "frozen_array"]
