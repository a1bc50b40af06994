"""File I/O room: images (OpenImageIO), OpenVDB volumes (native core), staged and atomic output.

Every file usdibl reads or writes, other than USD layers (``usdibl.usd``), goes through this
package: ``images`` (frames and textures), ``vdb`` (focal volumes), ``staging`` (atomic files,
staged output folders with a lock and an ownership record).
"""
