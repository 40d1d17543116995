//! Writes frames of the default scene as PGM files: `render_pgm OUT_DIR [FRAME] [CAMERAS]`.
use skywatch_sim::{CameraRenderer, Scene, SceneConfig};
use std::io::Write;

fn main() -> std::io::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = args.get(1).map(String::as_str).unwrap_or(".");
    let frame: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(100);
    let cams: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(4);
    let scene = Scene::new(&SceneConfig {
        cameras: cams,
        ..Default::default()
    })
    .expect("scene");
    for c in 0..cams {
        let t0 = std::time::Instant::now();
        let r = CameraRenderer::new(&scene, c).expect("camera");
        let setup = t0.elapsed();
        let mut img = vec![0u8; r.width() * r.height()];
        let t1 = std::time::Instant::now();
        for f in 0..30 {
            r.render(frame + f, &mut img, r.width());
        }
        let per = t1.elapsed() / 30;
        r.render(frame, &mut img, r.width());
        let mut f = std::fs::File::create(format!("{out}/cam{c}.pgm"))?;
        write!(f, "P5\n{} {}\n255\n", r.width(), r.height())?;
        f.write_all(&img)?;
        println!(
            "camera {c}: setup {setup:?}, render {per:?}/frame, truth {:?}",
            scene
                .truth(c, frame)
                .iter()
                .map(|b| (b.id, b.w.round(), b.h.round()))
                .collect::<Vec<_>>()
        );
    }
    Ok(())
}
