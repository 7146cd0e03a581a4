"""Parrot Mambo, as the paper models it (Table 17 of the RFBL+NHDO paper).

Values marked "assumed" are not given in the paper; docs/paper-reading.md says which reading
reproduces the published tables.
"""

from quadsil.model.airframe import PaperParams

MAMBO = PaperParams(
    name="mambo",
    mass_kg=0.063,  # Table 17, m
    gravity_m_s2=9.81,  # assumed (standard gravity rounded as in MATLAB examples)
    ixx_kg_m2=5.8286e-5,  # Table 17, I_x
    iyy_kg_m2=7.1691e-5,  # Table 17, I_y
    izz_kg_m2=1.0e-4,  # Table 17, I_z
    rotor_inertia_kg_m2=0.0,  # assumed: I_r is not given (errata: use 0)
    xi_x_n_s_m=0.075,  # Table 17, "aerodynamic coefficients xi_z, xi_psi, xi_x, xi_y"
    xi_y_n_s_m=0.075,  # Table 17
    xi_z_n_s_m=0.075,  # Table 17
    xi_phi_n_m_s=0.075,  # assumed: not given; errata: like the other damping terms
    xi_theta_n_m_s=0.075,  # assumed: as xi_phi
    xi_psi_n_m_s=0.075,  # Table 17
    arm_length_m=0.062,  # Table 17, l
    k_f=0.01,  # Table 17, k_F (not physical: hover near 4 rad/s; used only by the mixer)
    k_m=7.8263e-4,  # Table 17, k_M (mislabelled there as a thrust coefficient)
)
