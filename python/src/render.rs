//! `render()`: the current frame as an RGB array, drawn as the replays' pictures are
//! (`colmin_viz::scene`, the picture `colmin render --png` writes), from the episode's trace and
//! its result so far.

use crate::world::EnvCore;
use colmin_bench::trace::Trace;
use colmin_viz::replay::ReplayData;
use colmin_viz::scene::{self, SceneOptions};

/// The picture at the current time: (height, width, RGB bytes row by row).
pub fn rgb(core: &EnvCore, width: u32) -> Result<(usize, usize, Vec<u8>), String> {
    let trace = core
        .trace
        .as_ref()
        .ok_or("render: the environment records no trace (render_mode=\"rgb_array\", or record=True)")?;
    let result = core.preview().ok_or("render: nothing to draw")?;
    // The last recorded frame alone: the picture draws the moment, not the history.
    let last = Trace {
        dt: trace.dt,
        actors: trace.actors.clone(),
        frames: trace.frames.last().cloned().into_iter().collect(),
    };
    let t = last.duration();
    let data = ReplayData::new(&core.settings.scenario, &result, &last);
    let opts = SceneOptions { width, ..SceneOptions::default() };
    let pixmap = colmin_viz::raster::svg_to_pixmap(&scene::svg(&data, t, &opts), 1.0).map_err(|e| e.to_string())?;
    let (w, h) = (pixmap.width() as usize, pixmap.height() as usize);
    let mut out = Vec::with_capacity(w * h * 3);
    for px in pixmap.pixels() {
        let c = px.demultiply();
        out.extend_from_slice(&[c.red(), c.green(), c.blue()]);
    }
    Ok((h, w, out))
}
