"""Wave physics: pure, batched, device-agnostic torch (no Lightning, no I/O).

Potential-flow free-surface waves in Zakharov form (paper Eqs. 1-2), the HOSM series for the
vertical velocity (Eqs. 4-7), its time integration, the JONSWAP-TMA spectrum, spectral
derivatives and the free-surface residuals that the PINO loss is assembled from.
Space-time fields are shaped ``(..., nx, nt)``; snapshots ``(..., nx)``.
"""

# Each module declares its public names once, in its __all__; the package re-exports them.
from pinowave.physics import constants, dispersion, hosm, regions, residuals, spectral, spectrum
from pinowave.physics.constants import *  # noqa: F403
from pinowave.physics.dispersion import *  # noqa: F403
from pinowave.physics.hosm import *  # noqa: F403
from pinowave.physics.regions import *  # noqa: F403
from pinowave.physics.residuals import *  # noqa: F403
from pinowave.physics.spectral import *  # noqa: F403
from pinowave.physics.spectrum import *  # noqa: F403

__all__ = [
    name for module in (constants, dispersion, hosm, regions, residuals, spectral, spectrum) for name in module.__all__
]
