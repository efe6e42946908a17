"""Give a data directory to the runtime user without following links: the entrypoint's
root-only step, stdlib only (run as ``python3 -I -S own_data_dir.py DIR UID GID``).

A fresh Docker volume or a bind mount Docker created is root-owned, and whoever filled it
may have planted links: ``chown -R`` or ``find -exec chown`` would follow a symbolic link to
``/etc/passwd`` or ``/usr/local/bin`` and give its target to the runtime user, and a hard
link is the target itself. So the walk holds each directory open and works relative to it
(``os.fwalk``: a directory swapped for a link while it runs is not entered), never follows
a symbolic link (each is left alone, and named), changes each file through a descriptor
opened without following links after checking what it opened, and changes only what the
runtime user does not own yet (a large store is not rewritten at every start).

It creates the directory when missing and refuses, naming the path, one it cannot own
safely: the directory (or one on the way to it) a link, or not a directory; a file with
more than one hard link (the other name may be outside the volume); a device node; another
filesystem mounted inside it that the runtime user does not own. A chown the kernel does
not allow (root-squashed NFS, a rootless engine) is reported and left to the entrypoint's
writability check to explain.

Exit 0 when done, 1 when refused, 2 on bad arguments.
"""

from __future__ import annotations

import os
import stat
import sys

_OPEN_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NOCTTY | os.O_NONBLOCK | os.O_CLOEXEC


class UnsafeVolumeError(Exception):
    """The directory holds something it cannot give away safely; the message says what."""


def prepare(top: str) -> None:
    """Create ``top`` if missing, refusing a path that goes through a symbolic link (a
    link planted in a volume would take the walk, and a root ``mkdir``, elsewhere)."""
    path = os.path.abspath(top)
    existing = path
    while not os.path.lexists(existing):
        existing = os.path.dirname(existing)
    if os.path.realpath(existing) != existing:
        raise UnsafeVolumeError(
            f"the data directory {top} is reached through a symbolic link ({existing} is "
            f"{os.path.realpath(existing)}); give its real path"
        )
    os.makedirs(path, exist_ok=True)


def own(top: str, uid: int, gid: int, note: list[str]) -> None:
    """Chown ``top`` and everything under it not owned by ``uid`` to uid:gid, safely."""
    try:
        top_fd = os.open(top, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        what = "a symbolic link" if os.path.islink(top) else f"not a directory ({exc.strerror})"
        raise UnsafeVolumeError(
            f"the data directory {top} is {what}; mount a directory there"
        ) from exc
    try:
        device = os.fstat(top_fd).st_dev
        _own_fd(top_fd, top, uid, gid, note)
        for dirpath, dirnames, filenames, dir_fd in os.fwalk(
            ".", dir_fd=top_fd, follow_symlinks=False
        ):
            where = os.path.normpath(os.path.join(top, dirpath))
            for name in filenames:
                _own_entry(dir_fd, name, os.path.join(where, name), uid, gid, note)
            keep: list[str] = []
            for name in dirnames:
                path = os.path.join(where, name)
                if _enter(dir_fd, name, path, device, uid, gid, note):
                    keep.append(name)
            dirnames[:] = keep
    finally:
        os.close(top_fd)


def _enter(dir_fd: int, name: str, path: str, device: int, uid: int, gid: int,
           note: list[str]) -> bool:  # fmt: skip
    """Own a subdirectory; whether the walk goes into it (links and other filesystems: no)."""
    try:
        fd = os.open(name, _OPEN_FLAGS | os.O_DIRECTORY, dir_fd=dir_fd)
    except OSError:  # a symbolic link to a directory (ELOOP), or gone: never entered
        _own_entry(dir_fd, name, path, uid, gid, note)
        return False
    try:
        st = os.fstat(fd)
        if st.st_dev != device:
            if st.st_uid != uid:
                raise UnsafeVolumeError(
                    f"{path} is another filesystem mounted in the data directory; "
                    f"give it to {uid}:{gid} yourself"
                )
            note.append(f"left {path} alone: another filesystem, owned already")
            return False
        _own_fd(fd, path, uid, gid, note)
    finally:
        os.close(fd)
    return True


def _own_entry(dir_fd: int, name: str, path: str, uid: int, gid: int, note: list[str]) -> None:
    """A non-directory: links are named and left alone; anything else is opened without
    following links, checked through the descriptor, and changed through it."""
    try:
        st = os.stat(name, dir_fd=dir_fd, follow_symlinks=False)
    except FileNotFoundError:  # removed while the walk ran
        return
    if stat.S_ISLNK(st.st_mode):
        note.append(f"left the symbolic link {path} alone (not followed)")
        return
    if stat.S_ISBLK(st.st_mode) or stat.S_ISCHR(st.st_mode):
        raise UnsafeVolumeError(f"{path} is a device node; remove it from the data directory")
    if st.st_uid == uid:
        return
    if stat.S_ISSOCK(st.st_mode):  # cannot be opened; the node itself, never a link's target
        _chown_name(dir_fd, name, path, uid, gid, note)
        return
    try:
        fd = os.open(name, _OPEN_FLAGS, dir_fd=dir_fd)
    except OSError as exc:  # swapped for a link (ELOOP) or removed meanwhile: not ours
        note.append(f"left {path} alone: {exc.strerror}")
        return
    try:
        opened = os.fstat(fd)
        if not (stat.S_ISREG(opened.st_mode) or stat.S_ISFIFO(opened.st_mode)):
            raise UnsafeVolumeError(f"{path} changed while its owner was changed; start again")
        if opened.st_nlink > 1:
            raise UnsafeVolumeError(
                f"{path} has {opened.st_nlink} hard links, and the others may be files "
                "outside the data directory: remove it, or give it away yourself"
            )
        _own_fd(fd, path, uid, gid, note)
    finally:
        os.close(fd)


def _chown_name(dir_fd: int, name: str, path: str, uid: int, gid: int, note: list[str]) -> None:
    try:
        os.chown(name, uid, gid, dir_fd=dir_fd, follow_symlinks=False)
    except OSError as exc:
        note.append(f"could not chown {path} to {uid}:{gid}: {exc.strerror}")


def _own_fd(fd: int, path: str, uid: int, gid: int, note: list[str]) -> None:
    if os.fstat(fd).st_uid == uid:
        return
    try:
        os.fchown(fd, uid, gid)
    except OSError as exc:
        note.append(f"could not chown {path} to {uid}:{gid}: {exc.strerror}")


def main(argv: list[str]) -> int:
    if len(argv) != 3 or not (argv[1].isdigit() and argv[2].isdigit()):
        print("usage: own_data_dir.py DIR UID GID", file=sys.stderr)
        return 2
    note: list[str] = []
    try:
        prepare(argv[0])
        own(argv[0], int(argv[1]), int(argv[2]), note)
    except UnsafeVolumeError as exc:
        print(f"microstage entrypoint: refused: {exc}", file=sys.stderr)
        return 1
    finally:
        for line in note:
            print(f"microstage entrypoint: {line}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
