"""Stage I: the joint-torque actuators and their identification from measured kinematics (source Ch. II,
SPEC section 5): the actuator law (:mod:`.actuator`), the fitting problem (:mod:`.problem`), its
parameterisations and solvers (:mod:`.parameterisation`, :mod:`.solvers`), the identifiers (:mod:`.identify`,
:mod:`.strokes`, :mod:`.central`), a model's whole hand (:mod:`.hand`) and the forward simulation
(:mod:`.simulate`)."""
