"""Operator console: input devices, mapping profiles, command link, swarm status and TUI.

The package is called `console` rather than `operator` because `operator` is a
standard-library module that numpy and others import; shadowing it breaks them.
`swarmform.console.commands` also holds the agent-side receiver (`CommandState`)
so both ends of the operator link live, and are tested, together.
"""
