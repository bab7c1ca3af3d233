"""S2 adaptive backstepping with nonlinear disturbance observer (eq. 4.18, 4.33-4.34), JR2-3R torques."""
from mm_cosim.blocks import Param
from mm_cosim.control.backstepping import AdaptiveBacksteppingController
from mm_cosim.fmi.slave import BlockSlave


class _AdaptiveBackstepping(AdaptiveBacksteppingController):
    """:class:`AdaptiveBacksteppingController` with the observer's ``M_hat^-1 e2`` term as a
    parameter, ``observer_coupling`` (default true: the law as before).

    Why a switch: the term (``mm_cosim.control.disturbance_observer``) cancels the Lyapunov
    cross term ``-e2^T M^-1 e3`` in continuous time, but sampled at ``h`` it closes a loop of
    gain ~ ``h^2 K3 lambda_max(M_hat^-1)^2`` per step. On JR2-3R (lambda_max 5.9 1/(kg m^2),
    h = 1 ms) that is negligible; on the thesis prototype (lambda_max 2267: a 0.2-0.3 kg arm)
    at the microcontroller's h = 10 ms it diverges for every K3 >= 0.001 (measured,
    docs/hil.md Table 5.3 section). ``false`` runs the plain observer
    ``tau_hat_dot = K3 (tau_dis - tau_hat)``.
    """

    #: the FMU's description stays the law's (this class only adds the parameter)
    DESCRIPTION = (AdaptiveBacksteppingController.DESCRIPTION
                   or AdaptiveBacksteppingController.__doc__.strip().split("\n")[0])
    PARAMETERS = AdaptiveBacksteppingController.PARAMETERS + (
        Param("observer_coupling", True,
              description="observer with the M_hat^-1 e2 (Lyapunov cross) term; false: plain observer"),)

    def make_law(self, model):
        law = super().make_law(model)
        if law.observer is not None:  # read by bind_native (the C kernel's use_e2) after this
            law.observer.use_e2 = bool(self.p["observer_coupling"])
        return law


class AdaptiveBacksteppingControllerFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.control.backstepping.AdaptiveBacksteppingController`;
    parameter ``observer_coupling`` (Boolean, default true): see :class:`_AdaptiveBackstepping`."""

    DESCRIPTION = "S2 adaptive backstepping with nonlinear disturbance observer (eq. 4.18, 4.33-4.34), JR2-3R torques."

    block_class = _AdaptiveBackstepping
