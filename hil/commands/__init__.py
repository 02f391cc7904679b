"""The ``hil`` subcommands that are not a part of the product of their own: ``run``
(``hil run``), ``demo``, ``tasks``, ``dbc``, ``key``, ``vbus``. Each provides ``HELP``,
``add_arguments(parser)`` and ``main(args)`` (:mod:`hil.cli`)."""
