"""Errors raised by the filter state."""


class CovarianceError(FloatingPointError):
    """The state covariance failed a health check.

    Attributes: ``check`` ("non-finite", "non-symmetric" or "negative diagonal"), ``row``,
    ``col``, ``variable`` (name of the variable owning the bad row) and ``where``.
    """

    def __init__(self, check, row, col, variable, where="", detail=""):
        self.check = check
        self.row = int(row)
        self.col = int(col)
        self.variable = variable
        self.where = where
        msg = (f"covariance check failed ({check}) at [{row}, {col}] in the block of {variable}"
               + (f" after {where}" if where else "") + (f": {detail}" if detail else ""))
        super().__init__(msg)
