"""Read a run store with xarray and plot the final surface and the error history.

    remnant run --overwrite            # writes run.zarr
    python examples/read_store.py run.zarr surface.png
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import xarray as xr  # noqa: E402

path = sys.argv[1] if len(sys.argv) > 1 else "run.zarr"
out = sys.argv[2] if len(sys.argv) > 2 else "surface.png"

ds = xr.open_zarr(path)                       # dims come from the store's dimension_names
print(ds.attrs["status"], ds.attrs["array_name"], dict(ds.sizes))

surface = ds["surface"].isel(snapshot=-1)     # (y, x) in nm, NaN outside the aperture
fig, ax = plt.subplots(1, 2, figsize=(10, 4))
im = ax[0].imshow(surface - surface.mean(), origin="lower", cmap="RdBu_r",
                  extent=[float(ds.x[0]), float(ds.x[-1]), float(ds.y[0]), float(ds.y[-1])])
fig.colorbar(im, ax=ax[0], label="surface - mean [nm]")
ax[0].set_title(f"final surface, slot {int(ds.snapshot_slot[-1])}")
ax[0].set_xlabel("x [mm]")
ax[0].set_ylabel("y [mm]")
ds["rms_error"].plot(ax=ax[1], label="RMS e over all channels")
ds["max_abs_error"].plot(ax=ax[1], label="max |e| over all channels")
ax[1].set_yscale("log")
ax[1].set_xlabel("slot")
ax[1].set_ylabel("remnant error [nm]")   # one label for both curves; the legend tells them apart
ax[1].set_title("error history")
ax[1].legend()
fig.tight_layout()
fig.savefig(out, dpi=100)
print(f"wrote {out}")
