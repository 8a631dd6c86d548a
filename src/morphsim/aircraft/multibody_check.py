"""Independent Kane derivation of the three-body longitudinal model, eqs. (11)-(15).

:mod:`morphsim.aircraft.dynamics` codes eqs. (12)-(14) by hand. This module derives the same
equations from the geometry alone with :class:`sympy.physics.mechanics.KanesMethod`, so the mass
matrix E, the forces F and the morphing terms W can be checked term by term, and eq. (14) as printed
can be compared with the derivation (docs/multibody_check.md).

Geometry (the one dynamics.py assumes): inertial frame N (x forward, z down); body frame B pitched
by theta about y; reference point O is the wing pivot, with body-axis velocity ``u = V cos(alpha)``,
``w = V sin(alpha)``. The fuselage CG is ``b`` ahead of O; each inner wing's centroid is ``l_1/2``
along the wing, each outer wing's ``l_Delta = l_1 - l_2/2 + Delta``; the wings sweep aft by Lambda
about B.z. Lambda(t) and Delta(t) are prescribed (not coordinates). Loads: thrust along B.x, lift
and drag (wind axes) at the fuselage CG, pitching moment on the fuselage, gravity at each CG.

sympy is a test dependency only; nothing else in morphsim imports this module.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from morphsim.aircraft import dynamics
from morphsim.aircraft.dynamics import NOMINAL, MorphingState, Perturbation
from morphsim.aircraft.parameters import AircraftParameters

__all__ = [
    "KaneModel",
    "canonical",
    "derive_kane_equations",
    "kane_generalized_forces",
    "kane_generalized_mass_matrix",
    "kane_minus_paper",
    "kane_state_derivative",
    "lambdified_kane_model",
    "paper_equations",
    "printed_eq14_minus_kane",
]

# Order of the numeric arguments of the lambdified functions.
_STATE_ARGS = ("V", "alpha", "q", "theta")
_SHAPE_ARGS = ("Lam", "dLam", "ddLam", "Del", "dDel", "ddDel")
_MASS_ARGS = ("m_b", "m_1", "m_2", "J_y", "J_2", "J_3", "b", "l_1", "l_c")
_LOAD_ARGS = ("T", "D", "L", "M_y", "g")


@dataclass(frozen=True)
class KaneModel:
    """The Kane equations in the paper's variables, rows ``[Vdot, alphadot, qdot]``.

    Attributes
    ----------
    symbols
        Name -> sympy symbol. Shape symbols: ``Lam``, ``dLam``, ``ddLam`` (Lambda and its
        derivatives), ``Del``, ``dDel``, ``ddDel`` (Delta); ``l_c = l_1 - l_2/2`` so that
        ``l_Delta = l_c + Delta``; ``l_Delta`` is a separate symbol used by the paper-form terms.
    generalized_mass
        Symmetric 3x3 ``J^T M J`` where M is Kane's mass matrix in the speeds (u, w, q) and J maps
        ``(Vdot, alphadot, qdot)`` to ``(udot, wdot, qdot)``.
    generalized_forcing
        ``J^T f``, f being Kane's forcing in the speeds (u, w, q).
    E, F, W
        Paper form: ``E = diag(1, 1/V, 1) J^T M J``; ``F + W = diag(1, 1/V, 1) J^T f`` split into
        the part without (F) and with (W) shape rates, both in terms of ``l_c`` and ``Del``.
    hdot
        Climb rate from the kinematic equations (``-zdot`` of O in N).
    spanwise_inertia
        The panels' spanwise inertia symbol ``I_s`` (per panel), kept to show it only adds the
        constant ``4 I_s`` to the pitch inertia; it is 0 in E, F, W and the numeric model.
    """

    symbols: dict[str, Any]
    generalized_mass: Any
    generalized_forcing: Any
    E: Any
    F: Any
    W: Any
    hdot: Any
    spanwise_inertia: Any


def canonical(expr):
    """A canonical form of a polynomial in sines and cosines (for exact comparisons).

    Sums of angles are expanded and every ``cos(x)**n`` with ``n >= 2`` is reduced with
    ``cos^2 = 1 - sin^2``, so two expressions equal as trigonometric functions have identical
    canonical forms. Much faster than ``trigsimp`` on these expressions.

    Parameters
    ----------
    expr
        A sympy expression.

    Returns
    -------
    sympy.Expr
        The expanded, reduced expression.
    """
    import sympy as sp

    def is_cos_square(e) -> bool:
        return e.is_Pow and isinstance(e.base, sp.cos) and e.exp.is_Integer and e.exp >= 2

    def reduce(e):
        x = e.base.args[0]
        return (1 - sp.sin(x) ** 2) * sp.cos(x) ** (e.exp - 2)

    expr = sp.expand(sp.expand_trig(sp.sympify(expr)))
    while expr.has(sp.cos) and expr.find(is_cos_square):
        expr = sp.expand(expr.replace(is_cos_square, reduce))
    return expr


@functools.cache
def derive_kane_equations() -> KaneModel:
    """Derive the three-body equations with KanesMethod (cached; about 1 s).

    Returns
    -------
    KaneModel
        Symbolic mass matrix and forcing, in the speeds (V, alpha, q) and in the paper's form.
    """
    import sympy as sp
    from sympy.physics import mechanics as me

    t = me.dynamicsymbols._t
    x_n, z_n, theta = me.dynamicsymbols("x_N z_N theta")
    u, w, q = me.dynamicsymbols("u w q")
    Lam_t, Del_t = me.dynamicsymbols("Lambda Delta")  # prescribed shape, not coordinates
    m_b, m_1, m_2, J_y, J_2, J_3, I_s = sp.symbols("m_b m_1 m_2 J_y J_2 J_3 I_s", positive=True)
    b, l_1, l_c, l_Delta = sp.symbols("b l_1 l_c l_Delta", positive=True)
    T, D, L, M_y, g = sp.symbols("T D L M_y g", real=True)
    V = sp.Symbol("V", positive=True)
    alpha = sp.Symbol("alpha", real=True)

    N = me.ReferenceFrame("N")
    B = N.orientnew("B", "Axis", (theta, N.y))
    B.set_ang_vel(N, q * B.y)  # q is a generalized speed, not thetadot
    pivot = me.Point("O")
    pivot.set_vel(N, u * B.x + w * B.z)

    # Wing frames: x chordwise, y along the right (+) or left (-) span, z = B.z (thin plates).
    # Sweeping aft turns the right span axis B.y towards -B.x: +Lambda about B.z; left: -Lambda.
    signs = {"R": 1, "L": -1}
    wings = {
        side: B.orientnew(f"W{side}", "Axis", (sign * Lam_t, B.z)) for side, sign in signs.items()
    }

    def particle_point(name: str, position) -> me.Point:
        # Velocity from the time derivative of the position, so a sliding panel (Delta(t)) and
        # the sweeping frames are both handled without assuming the point is fixed in any frame.
        point = pivot.locatenew(name, position)
        point.set_vel(N, pivot.vel(N) + position.dt(N))
        return point

    fuselage_cg = particle_point("P_b", b * B.x)
    fuselage_inertia = (me.inertia(B, 0, J_y, 0), fuselage_cg)
    bodies = [me.RigidBody("fuselage", fuselage_cg, B, m_b, fuselage_inertia)]
    loads = [(fuselage_cg, m_b * g * N.z)]
    for side, frame in wings.items():
        span = signs[side] * frame.y
        for panel, mass, J_panel, radius in (
            ("inner", m_1, J_2, l_1 / 2),
            ("outer", m_2, J_3, l_c + Del_t),
        ):
            cg = particle_point(f"P_{panel}_{side}", radius * span)
            # Chordwise I_s + J, spanwise I_s, normal = sum (thin plate): pitch I_s + J sin^2.
            inertia = me.inertia(frame, I_s + J_panel, I_s, 2 * I_s + J_panel)
            bodies.append(me.RigidBody(f"{panel}_{side}", cg, frame, mass, (inertia, cg)))
            loads.append((cg, mass * g * N.z))

    alpha_t = sp.atan2(w, u)  # only through the wind-axis directions below
    wind_x = sp.cos(alpha_t) * B.x + sp.sin(alpha_t) * B.z
    wind_up = sp.sin(alpha_t) * B.x - sp.cos(alpha_t) * B.z  # lift: perpendicular, "up"
    loads += [
        (pivot, T * B.x),
        (fuselage_cg, -D * wind_x + L * wind_up),
        (B, M_y * B.y),
    ]

    kd = [
        x_n.diff(t) - (u * sp.cos(theta) + w * sp.sin(theta)),
        z_n.diff(t) - (-u * sp.sin(theta) + w * sp.cos(theta)),
        theta.diff(t) - q,
    ]
    kane = me.KanesMethod(N, q_ind=[x_n, z_n, theta], u_ind=[u, w, q], kd_eqs=kd)
    kane.kanes_equations(bodies, loads)
    mass_uwq, forcing_uwq = kane.mass_matrix, kane.forcing

    # Plain symbols for the prescribed shape, then polar speeds u = V cos(alpha), w = V sin(alpha).
    shape_names = "Lambda Lambda_d Lambda_dd Delta Delta_d Delta_dd"
    Lam, dLam, ddLam, Del, dDel, ddDel = sp.symbols(shape_names, real=True)
    q_s, theta_s = sp.symbols("q theta", real=True)
    to_plain = {
        Lam_t.diff(t, 2): ddLam,
        Lam_t.diff(t): dLam,
        Lam_t: Lam,
        Del_t.diff(t, 2): ddDel,
        Del_t.diff(t): dDel,
        Del_t: Del,
        u: V * sp.cos(alpha),
        w: V * sp.sin(alpha),
        q: q_s,
        theta: theta_s,
    }

    def plain(expr):
        expr = me.msubs(expr, to_plain)
        # atan2(V sin a, V cos a) = a for V > 0 and |a| < pi; atan2 only comes from the wind axes.
        return expr.replace(sp.atan2, lambda y, x: alpha)

    mass_uwq = plain(mass_uwq)
    forcing_uwq = plain(forcing_uwq)
    # (udot, wdot) = J (Vdot, alphadot) exactly (a point transformation: no extra quadratic terms).
    jac = sp.Matrix(
        [
            [sp.cos(alpha), -V * sp.sin(alpha), 0],
            [sp.sin(alpha), V * sp.cos(alpha), 0],
            [0, 0, 1],
        ]
    )
    generalized_mass = (jac.T * mass_uwq * jac).applyfunc(canonical)
    generalized_forcing = (jac.T * forcing_uwq).applyfunc(canonical)
    row_scale = sp.diag(1, 1 / V, 1)
    spanwise_zero = {I_s: 0}
    E = (row_scale * generalized_mass).subs(spanwise_zero).applyfunc(canonical)
    rhs = (row_scale * generalized_forcing).subs(spanwise_zero).applyfunc(canonical)
    rates = {dLam: 0, ddLam: 0, dDel: 0, ddDel: 0}
    F = rhs.subs(rates)
    W = (rhs - F).applyfunc(canonical)
    hdot = canonical(plain(-kane.kindiffdict()[z_n.diff(t)]))

    symbols = {
        "V": V,
        "alpha": alpha,
        "q": q_s,
        "theta": theta_s,
        "Lam": Lam,
        "dLam": dLam,
        "ddLam": ddLam,
        "Del": Del,
        "dDel": dDel,
        "ddDel": ddDel,
        "m_b": m_b,
        "m_1": m_1,
        "m_2": m_2,
        "J_y": J_y,
        "J_2": J_2,
        "J_3": J_3,
        "b": b,
        "l_1": l_1,
        "l_c": l_c,
        "l_Delta": l_Delta,
        "T": T,
        "D": D,
        "L": L,
        "M_y": M_y,
        "g": g,
    }
    return KaneModel(
        symbols=symbols,
        generalized_mass=generalized_mass,
        generalized_forcing=generalized_forcing,
        E=E,
        F=F,
        W=W,
        hdot=hdot,
        spanwise_inertia=I_s,
    )


def paper_equations(corrected: bool = False) -> tuple[Any, Any, Any]:
    """E (eq. 12 with eq. 15), F (eq. 13) and W (eq. 14) typed from the paper, rows 1-3.

    Parameters
    ----------
    corrected
        If true, W has the four corrections of docs/multibody_check.md (Lambda' for Lambda'' in
        W_1's Coriolis term; -2 and 1 for -3 and 2 in the outer-wing bracket of W_1 and W_2; 4 for
        2 in W_3's wing-inertia term); otherwise eq. (14) exactly as printed.

    Returns
    -------
    tuple
        ``(E, F, W)``: a 3x3 and two 3x1 sympy matrices in the symbols of
        :func:`derive_kane_equations`, with ``l_Delta`` as its own symbol.
    """
    import sympy as sp

    s = derive_kane_equations().symbols
    V, alpha, q, theta = s["V"], s["alpha"], s["q"], s["theta"]
    m_b, m_1, m_2, J_y, J_2, J_3 = (s[k] for k in ("m_b", "m_1", "m_2", "J_y", "J_2", "J_3"))
    b, l_1, l_D = s["b"], s["l_1"], s["l_Delta"]
    T, D, L, M_y, g = (s[k] for k in _LOAD_ARGS)
    dL, ddL, dD, ddD = s["dLam"], s["ddLam"], s["dDel"], s["ddDel"]
    sL, cL = sp.sin(s["Lam"]), sp.cos(s["Lam"])
    sa, ca = sp.sin(alpha), sp.cos(alpha)

    m_t = m_b + 2 * m_1 + 2 * m_2
    e = l_1 * m_1 * sL + 2 * m_2 * l_D * sL - m_b * b
    E33 = m_b * b**2 + sL**2 * (l_1**2 * m_1 / 2 + 2 * m_2 * l_D**2 + 2 * (J_2 + J_3)) + J_y
    E = sp.Matrix([[m_t, 0, sa * e], [0, m_t * V, ca * e], [sa * e, V * ca * e, E33]])
    F = sp.Matrix(
        [
            T * ca - D - m_t * g * sp.sin(theta - alpha) - q**2 * ca * e,
            -sa * T - L + m_t * g * sp.cos(theta - alpha) + m_t * q * V + q**2 * sa * e,
            b * sa * D + b * ca * L + M_y + g * sp.cos(theta) * e + q * V * ca * e,
        ]
    )

    # (outer-bracket Delta'Lambda' factor, l_Delta Lambda'^2 factor, W1 Coriolis rate, W3 factor)
    k_dd, k_ll, coriolis, k_j = (-2, 1, dL, 4) if corrected else (-3, 2, ddL, 2)
    inner = dL**2 * sL - ddL * cL
    outer = k_dd * dD * dL * cL - ddD * sL + k_ll * l_D * dL**2 * sL - ddL * l_D * cL
    outer_rate = 4 * q * dD * sL + 4 * q * l_D * dL * cL
    W = sp.Matrix(
        [
            -m_1 * l_1 * ca * inner
            - 2 * m_2 * ca * outer
            - 2 * q * m_1 * l_1 * coriolis * sa * cL
            - m_2 * sa * outer_rate,
            m_1 * l_1 * sa * inner
            + 2 * m_2 * sa * outer
            - 2 * q * m_1 * l_1 * dL * ca * cL
            - m_2 * ca * outer_rate,
            -q * m_1 * l_1**2 * dL * sL * cL
            - 2 * m_2 * l_D * sL * (2 * q * dD * sL + 2 * q * l_D * dL * cL)
            - k_j * q * dL * (J_2 + J_3) * sL * cL,
        ]
    )
    return E, F, W


def _in_paper_symbols(expr):
    # The derivation uses l_c + Delta; the paper uses l_Delta. Delta itself must then drop out.
    s = derive_kane_equations().symbols
    return canonical(expr.subs(s["l_c"], s["l_Delta"] - s["Del"]))


def kane_minus_paper(corrected: bool = False) -> tuple[Any, Any, Any]:
    """Kane's E, F, W minus eqs. (12), (13), (14), in canonical form.

    Parameters
    ----------
    corrected
        Compare W with the corrected eq. (14) instead of the printed one.

    Returns
    -------
    tuple
        ``(dE, dF, dW)`` sympy matrices; zero where the paper agrees with the derivation.
    """
    model = derive_kane_equations()
    E, F, W = paper_equations(corrected)
    return tuple(
        (_in_paper_symbols(kane) - canonical(paper)).applyfunc(canonical)
        for kane, paper in ((model.E, E), (model.F, F), (model.W, W))
    )


def printed_eq14_minus_kane() -> tuple[Any, Any, Any]:
    """W_i of eq. (14) as printed minus the Kane derivation, each collected by mass and inertia.

    Returns
    -------
    tuple
        ``(dW1, dW2, dW3)`` sympy expressions; each nonzero term is a misprint.
    """
    import sympy as sp

    s = derive_kane_equations().symbols
    _, _, dW = kane_minus_paper(corrected=False)
    masses = [s["m_1"], s["m_2"], s["J_2"], s["J_3"]]
    return tuple(sp.collect(sp.factor_terms(-d), masses) for d in dW)


@functools.cache
def lambdified_kane_model() -> dict[str, Any]:
    """The Kane model as numpy functions, built once (cached).

    Returns
    -------
    dict
        ``"mass"`` (3x3 ``J^T M J``), ``"forcing"`` (3x1 ``J^T f``) and ``"hdot"``, each a function
        of the values of ``V alpha q theta``, the shape ``Lambda, Lambda', Lambda'', Delta, Delta',
        Delta''``, the masses ``m_b m_1 m_2 J_y J_2 J_3 b l_1 l_c`` and the loads ``T D L M_y g``,
        in that order.
    """
    import sympy as sp

    model = derive_kane_equations()
    s = model.symbols
    args = [s[k] for k in (*_STATE_ARGS, *_SHAPE_ARGS, *_MASS_ARGS, *_LOAD_ARGS)]
    no_spanwise = {model.spanwise_inertia: 0}
    return {
        "mass": sp.lambdify(args, model.generalized_mass.subs(no_spanwise), "numpy"),
        "forcing": sp.lambdify(args, model.generalized_forcing.subs(no_spanwise), "numpy"),
        "hdot": sp.lambdify(args, model.hdot, "numpy"),
    }


def _arguments(
    state,
    elevator_rad,
    throttle_pct,
    params: AircraftParameters,
    morph: MorphingState,
    perturbation: Perturbation,
    with_loads: bool = True,
) -> list:
    # Numeric values in the order of lambdified_kane_model's arguments. Only the external loads come
    # from dynamics.py (aero_loads), so the two models see the same T, D, L, M_y.
    V, alpha, q, theta, h = (float(x) for x in state)
    k = 1.0 + perturbation.mass  # scales every mass and inertia, as dynamics.mass_properties does
    sweep_max = np.radians(params.max_sweep_deg)
    l_1 = params.inner_wing_length_m
    shape = [
        morph.sweep_ratio * sweep_max,
        morph.sweep_rate * sweep_max,
        morph.sweep_accel * sweep_max,
        morph.span_ratio * l_1,
        morph.span_rate * l_1,
        morph.span_accel * l_1,
    ]
    masses = [
        k * params.body_mass_kg,
        k * params.inner_wing_mass_kg,
        k * params.outer_wing_mass_kg,
        k * params.body_inertia_kgm2,
        k * params.inner_wing_inertia_kgm2,
        k * params.outer_wing_inertia_kgm2,
        params.body_cg_offset_m,
        l_1,
        l_1 - 0.5 * params.outer_wing_length_m,
    ]
    if with_loads:
        loads = dynamics.aero_loads(
            V, alpha, h, elevator_rad, throttle_pct, params, morph, perturbation
        )
        forces = [loads.thrust, loads.drag, loads.lift, loads.moment, params.gravity_mps2]
    else:
        forces = [0.0] * len(_LOAD_ARGS)
    return [V, alpha, q, theta, *shape, *masses, *forces]


def kane_generalized_mass_matrix(
    alpha, V, params: AircraftParameters, morph: MorphingState, perturbation: Perturbation = NOMINAL
) -> np.ndarray:
    """Kane's symmetric generalized mass matrix, padded to 5x5 with ones for theta and h.

    Parameters
    ----------
    alpha, V
        Angle of attack (rad) and speed of the pivot (m/s).
    params, morph, perturbation
        As for :func:`morphsim.aircraft.dynamics.generalized_mass_matrix`.

    Returns
    -------
    numpy.ndarray
        5x5; the 3x3 block is ``J^T M J`` in the rates (V, alpha, q).
    """
    args = _arguments(
        [V, alpha, 0.0, 0.0, 0.0], 0.0, 0.0, params, morph, perturbation, with_loads=False
    )
    G = np.eye(5)
    G[:3, :3] = np.asarray(lambdified_kane_model()["mass"](*args), dtype=float)
    return G


def kane_generalized_forces(
    state,
    elevator_rad,
    throttle_pct,
    params: AircraftParameters,
    morph: MorphingState,
    perturbation: Perturbation = NOMINAL,
) -> np.ndarray:
    """Kane's right-hand side in the paper's form, ``[F1+W1, F2+W2, F3+W3, q, hdot]``.

    Row 2 is the alpha-rate equation divided by V, as in eq. (11), so it compares directly with
    :func:`morphsim.aircraft.dynamics.generalized_forces`.

    Parameters
    ----------
    state, elevator_rad, throttle_pct, params, morph, perturbation
        As for :func:`morphsim.aircraft.dynamics.generalized_forces`.

    Returns
    -------
    numpy.ndarray
        Shape (5,).
    """
    args = _arguments(state, elevator_rad, throttle_pct, params, morph, perturbation)
    f = np.asarray(lambdified_kane_model()["forcing"](*args), dtype=float).ravel()
    f[1] /= args[0]
    return np.array([*f, args[2], float(lambdified_kane_model()["hdot"](*args))])


def kane_state_derivative(
    state,
    elevator_rad,
    throttle_pct,
    params: AircraftParameters,
    morph: MorphingState,
    perturbation: Perturbation = NOMINAL,
) -> np.ndarray:
    """``[Vdot, alphadot, qdot, thetadot, hdot]`` from the Kane model.

    Parameters
    ----------
    state
        ``[V, alpha, q, theta, h]`` (m/s, rad, rad/s, rad, m).
    elevator_rad, throttle_pct
        Controls, as for :func:`morphsim.aircraft.dynamics.state_derivative`.
    params
        Aircraft parameters; gravity is ``params.gravity_mps2``.
    morph
        Shape and its first and second time derivatives.
    perturbation
        Model perturbations: the aero ones act through ``dynamics.aero_loads``; ``mass`` scales
        every mass and inertia by ``1 + mass``.

    Returns
    -------
    numpy.ndarray
        Shape (5,).
    """
    numeric = lambdified_kane_model()
    args = _arguments(state, elevator_rad, throttle_pct, params, morph, perturbation)
    G = np.asarray(numeric["mass"](*args), dtype=float)
    f = np.asarray(numeric["forcing"](*args), dtype=float).ravel()
    rates = np.linalg.solve(G, f)
    return np.array([*rates, args[2], float(numeric["hdot"](*args))])
