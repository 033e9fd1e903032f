"""A vendor-style servo amplifier as a PythonFMU co-simulation slave (not ehss-fmi's code).

It is what a supplier would ship: its own names and engineering units, and a
modelDescription.xml that declares *no* units at all:

    inputs     pos_fb   position feedback, mm
               pos_sp   position set point, mm
    output     i_cmd    valve current command, mA
    parameters Kp_gain  proportional gain, mA/mm
               i_limit  current limit, mA (|i_cmd| <= i_limit; 0: no limit)

The law is a proportional position loop in the vendor's own units, evaluated when the
master reads i_cmd (direct feedthrough, as most amplifiers are):

    i_cmd = clamp(Kp_gain * (pos_sp - pos_fb), -i_limit, i_limit)

Build it with ``pythonfmu build -f VendorServoAmp.py`` or, as run_example.py does,
``pythonfmu.FmuBuilder.build_FMU``.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class VendorServoAmp(Fmi2Slave):
    author = "ACME Servo GmbH (example vendor)"
    description = "Servo amplifier, position loop P (pos_fb, pos_sp in mm; i_cmd in mA)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.pos_fb = 0.0
        self.pos_sp = 0.0
        self.i_cmd = 0.0
        self.Kp_gain = 20.0
        self.i_limit = 0.0
        self.register_variable(Real("pos_fb", causality=Fmi2Causality.input,
                                    description="position feedback [mm]"))
        self.register_variable(Real("pos_sp", causality=Fmi2Causality.input,
                                    description="position set point [mm]"))
        self.register_variable(Real("i_cmd", causality=Fmi2Causality.output,
                                    description="valve current command [mA]"))
        self.register_variable(Real("Kp_gain", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable,
                                    description="proportional gain [mA/mm]"))
        self.register_variable(Real("i_limit", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable,
                                    description="current limit [mA], 0 = none"))

    def _update(self):
        i = self.Kp_gain * (self.pos_sp - self.pos_fb)
        if self.i_limit > 0.0:
            i = max(-self.i_limit, min(self.i_limit, i))
        self.i_cmd = i

    def get_real(self, vrs):
        self._update()
        return super().get_real(vrs)

    def do_step(self, current_time, step_size):
        self._update()
        return True
