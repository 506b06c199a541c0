"""`mav-explore demo`: placeholder until the demo is written."""


def add_parser(commands) -> None:
    parser = commands.add_parser("demo", help="run the end-to-end demo")
    parser.set_defaults(run=lambda args: print("demo: not yet"))
