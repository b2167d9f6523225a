"""Offline certification: assumption checks, the paper's bounds, and sound
verification of the Lyapunov decrease regions of Theorems 1 and 4.

Modules: `intervals` (outward-rounded interval arithmetic over CasADi SX Functions),
`closed_loop` (the full V̇_i along the closed loop), `verify` (branch and bound),
`bounds` (ρ₁ and its probability, λ, ρ₂, ρ_max of (30)–(32)), `checks` (Assumptions
1–4 and the standing conditions on a Scenario), `certify` (the whole run and its
certificate), `report` (certificate.json and report.html), `cli` (`formsafe certify`).
"""
