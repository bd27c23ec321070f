"""``misreward stages``: list a results root's stages, and carry finished ones (and the saved work
of unfinished policies and reward models) to another machine as one bundle file."""

from __future__ import annotations

from pathlib import Path


def _list(args) -> None:
    from misreward.stage_bundles import list_stages, under_way

    infos = list_stages(args.root)
    for info in infos:
        built = f"{info.seconds:9.0f} s" if info.seconds is not None else "        — "
        print(f"{info.path:28s} {'finished' if info.finished else 'unfinished':10s} {info.bytes / 1e6:9.2f} MB {built}")
    for path, kept in (going := under_way(args.root)):
        print(f"{path:28s} {'under way':10s} saved: {kept}")
    done = [i for i in infos if i.finished]
    print(f"{len(done)} finished stages of {len(infos)}, {sum(i.bytes for i in done) / 1e6:.1f} MB, "
          f"{sum(i.seconds or 0 for i in done) / 3600:.2f} h of recorded training or build time"
          + (f"; {len(going)} under way with saved work (`stages export --pieces` carries it)" if going else ""))


def _export(args) -> None:
    from misreward.stage_bundles import export_stages

    index = export_stages(args.root, args.file, tuple(args.kind), tuple(args.hash), args.pieces, tuple(args.not_in),
                          args.reward_states)
    size = sum(s["bytes"] for s in index["stages"])
    print(f"exported {len(index['stages'])} stages ({size / 1e6:.1f} MB before compression)"
          + (f" and the pieces or saved training states of {len(index['pieces'])} more" if index["pieces"] else "")
          + f" to {args.file}")


def _import(args) -> None:
    from misreward.stage_bundles import import_stages

    print(import_stages(args.file, args.root).line())


def add_commands(sub) -> None:
    p = sub.add_parser("stages", help="list a results root's stages; export finished ones to a bundle file and "
                                      "import it into another root (to go on with a run or study elsewhere)")
    verbs = p.add_subparsers(dest="verb", required=True)
    ls = verbs.add_parser("list", help="each stage: kind/hash, finished or not, size, training (or build) time")
    ls.add_argument("root", type=Path, help="a results root (the --out of a run or study)")
    ls.set_defaults(func=_list)
    ex = verbs.add_parser("export", help="pack finished stages (verified by digest) into a .tar.gz")
    ex.add_argument("root", type=Path, help="a results root (the --out of a run or study)")
    ex.add_argument("file", type=Path, help="the bundle to write (.tar.gz)")
    ex.add_argument("--kind", action="append", default=[], help="only stages of this kind (policies, rewards, ...); repeatable")
    ex.add_argument("--hash", action="append", default=[], help="only stages whose hash starts so; repeatable")
    ex.add_argument("--pieces", action="store_true", help="also the resumable pieces of policies and reward models not finished yet "
                                                           "(those --kind and --hash choose)")
    ex.add_argument("--reward-states", action="store_true",
                    help="finished reward models as their final training state, from which the rerun rebuilds each "
                         "in seconds (0.2 MB against 6 MB for a Feeding L reward), where they kept one")
    ex.add_argument("--not-in", action="append", default=[], type=Path, metavar="BUNDLE",
                    help="leave out the stages this bundle holds (to export only what is new); repeatable")
    ex.set_defaults(func=_export)
    im = verbs.add_parser("import", help="unpack a bundle into a results root; each stage is verified first "
                                         "and one finished there already is kept")
    im.add_argument("file", type=Path, help="a bundle written by `misreward stages export`")
    im.add_argument("root", type=Path, help="the results root to add the stages to (made if missing)")
    im.set_defaults(func=_import)
