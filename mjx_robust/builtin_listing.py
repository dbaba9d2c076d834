"""What ``mjx-robust list`` shows of the built-in scenarios, without importing their families.

Generated from the scenarios' specs by ``python scripts/scenario_listing.py``; do not edit
(``tests/test_layout.py`` checks that it matches the specs).
"""

# fmt: off
LISTING = {
    'cartpole-lqr': {'dim_x': 4, 'dim_y': 7, 'failure': 'J >= 1: the pole leans past 0.5 rad or the cart leaves +-1.6 m', 'description': "dm-control's cart-pole (MJX builder): LQR gain multipliers vs masses, damping, motor, initial state, a push"},
    'f16-gcas': {'dim_x': 1701, 'dim_y': 5, 'failure': 'crash: the flight reaches the ground (every crash has J >= 20)', 'description': 'F-16 ground collision avoidance: GCAS + gated neural residual vs initial (h, phi, theta, p, q)'},
    'finger-turn': {'dim_x': 5, 'dim_y': 7, 'failure': 'J >= 1: the spinner never reaches 1 rad within 2 s', 'description': "dm-control's finger flicks its spinner to 1 rad (MJX builder, contacts): periodic PD motion vs damping, friction, mass, motors"},
    'formation-10': {'dim_x': 100, 'dim_y': 1263, 'failure': "J >= 20: the comm graph's lambda_2 collapses or the goal is missed", 'description': '10 drones fly to a goal in an MLP wind field, keeping lambda_2 of their comm graph up'},
    'formation-5': {'dim_x': 30, 'dim_y': 1228, 'failure': "J >= 20: the comm graph's lambda_2 collapses or the goal is missed", 'description': '5 drones fly to a goal in an MLP wind field, keeping lambda_2 of their comm graph up'},
    'grid-14': {'dim_x': 32, 'dim_y': 20, 'failure': 'limit violations of >= 0.01 p.u. in total, or a power flow that does not converge', 'description': 'AC dispatch on IEEE 14-bus under line failures (gen P/|V|, loads P/Q; one state per line)'},
    'grid-57': {'dim_x': 98, 'dim_y': 80, 'failure': 'limit violations of >= 0.01 p.u. in total, or a power flow that does not converge', 'description': 'AC dispatch on IEEE 57-bus under line failures (gen P/|V|, loads P/Q; one state per line)'},
    'push-box': {'dim_x': 4, 'dim_y': 6, 'failure': 'J >= 1: the box ends short of x = 0.38 m or more than 6 cm off the line', 'description': 'a paddle pushes a free box along a line (MJX builder, contacts): push gains vs box mass, frictions, offset, a shove'},
    'push-franka': {'dim_x': 1218, 'dim_y': 7, 'failure': 'J >= 1: the object tips or is not pushed clear', 'description': 'Franka-like arm pushes a bottle (MJX contact scene): policy MLP (noisy h, r) -> push height, force'},
    'search-12v20': {'dim_x': 120, 'dim_y': 200, 'failure': 'some hider escapes: its closest approach to every seeker exceeds the sensing range r', 'description': 'search-evasion, 12 seekers vs 20 hiders, Bezier paths, 12.8 x 4.0 m, 100 s'},
    'search-3v5': {'dim_x': 30, 'dim_y': 50, 'failure': 'some hider escapes: its closest approach to every seeker exceeds the sensing range r', 'description': 'search-evasion at the hardware size: 3 seekers vs 5 hiders, 3.2 x 2.0 m, r = 0.25 m'},
    'search-6v10': {'dim_x': 60, 'dim_y': 100, 'failure': 'some hider escapes: its closest approach to every seeker exceeds the sensing range r', 'description': 'search-evasion, 6 seekers vs 10 hiders, Bezier paths, 6.4 x 4.0 m, 100 s'},
    'toy-gaussian': {'dim_x': 2, 'dim_y': 2, 'failure': 'J >= 2', 'description': 'closed-form Gaussian posteriors: y ~ N(0, I), J = a |y - x|^2 (tests, examples)'},
    'walker-stand': {'dim_x': 4, 'dim_y': 10, 'failure': 'J >= 1: the torso pitches past 0.5 rad or drops 0.25 m', 'description': "dm-control's planar walker stands (MJX builder): PD + ankle balance gains vs torso mass, foot friction, motors, a push"},
}
