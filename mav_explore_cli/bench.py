"""`mav-explore bench`: placeholder until the bench is written."""


def add_parser(commands) -> None:
    parser = commands.add_parser("bench", help="run the end-to-end bench")
    parser.set_defaults(run=lambda args: print("bench: not yet"))
