"""Subcommands of ``hotrod``; each module has ``add_arguments(parser)`` and ``run(args)``.

One module per subcommand (``hotrod_nlp.commands.<name>``, the module paths of the registry
:data:`hotrod_nlp.cli.COMMANDS`), each importing what it needs at module level:
:mod:`hotrod_nlp.cli` imports only the chosen subcommand's module, so a command pays
for its own dependencies and no others.  Shared pieces (log arguments, JSON output,
progress) are in :mod:`hotrod_nlp.commands.common`.  The library never imports this
package.
"""
