"""Workflows: the multi-step jobs behind some ``rvaf`` commands, each a plain function.

A workflow composes several RVAF libraries at once: ``quickstart`` (simulated demonstrations →
training → evaluation), ``ablation`` (the quickstart per attention variant and seed, with
``attention_focus`` measuring where each model looks), ``bridge_collect`` (demonstrations
recorded over the Zenoh bridge, from a simulated or a real robot) and ``deploy_session`` (a
robot, a policy and ``rvaf_robot.deploy.run_deploy`` wired together). No single library can own
one, because the libraries must not import each other (rvaf-model imports neither rvaf-sim
nor rvaf-robot, and neither of those imports rvaf-model), so they live here, beside the
command line that is their first caller.

Each is a function of typed arguments (a frozen config or a request) that returns a result and
reports progress through an ``echo`` callable where it has any: it imports no Typer, so it is
called and tested directly. ``rvaf_cli.commands`` is the Typer layer over them: it parses the
arguments, calls the workflow or library function, and presents the result.
"""
