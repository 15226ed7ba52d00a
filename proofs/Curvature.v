(** * K from the arm's geometry: E_lin = K h^2 / 2 is a theorem (Errors.v's K, proofs/estimate_K.py).

    The chain of Reach.v along one tick's joint-space segment q + tau Delta:

    - [chain_derivative]: tau -> p(q + tau Delta) is differentiable, its derivative [pvel]
      (the Jacobian times Delta: joint i contributes Delta_i e_z x (the rest of the chain), rotated);
    - [chain_speed]: |pvel| <= sum_i w_i |Delta_i| (so |dp/dq_i| <= w_i, [reach_weights]);
    - [chain_velocity_lipschitz]: |pvel(s) - pvel(t)| <= C |s - t| with
      C = sum_{i,k} |Delta_i| |Delta_k| w_max(i,k) ([curv], by induction over the chain);
    - [curvature_bound]: C <= K |Delta|^2 with K = sum_i w_i ([K_of]): the weights do not grow
      along the chain, so w_max(i,k) <= sqrt(w_i w_k), and Cauchy-Schwarz;
    - [geometric_linearisation]: for a face with a unit normal, one tick's linearisation error
      |d(q + Delta) - d(q) + n.(J Delta)| <= K |Delta|^2 / 2 — Errors.v's
      [linearisation_error_half] with both of its hypotheses (differentiability, the Lipschitz
      derivative) discharged from the geometry;
    - [geometric_linearisation_budget]: along a trajectory with |Delta_k| <= H, E_lin = K H^2 / 2,
      the [linearisation] hypothesis of Errors.v's [budget_invariant] and Budget.v's theorems.

    For the MPL's endpoint K = 2.97 m/rad^2 (tests/test_proof_binding.py computes it from the arm
    file), above the sampled 0.79 of proofs/estimate_K.py, as a bound must be. *)

From Coq Require Import Reals Lra Psatz List.
From Coquelicot Require Import Coquelicot.
From QPSafe Require Import Invariance Errors Sampling Budget Reach.
Import ListNotations.
Open Scope R_scope.

(** ** The derivative along the segment *)

Fixpoint pvel (L : list Link) (tf : V3) (js : list (R * R)) (t : R) : V3 :=
  match L, js with
  | l :: ls, (qi, di) :: js' =>
      mv (lrot l) (rotz (qi + t * di) (vadd (vscale di (perp (ppos ls tf js' t))) (pvel ls tf js' t)))
  | _, _ => vzero
  end.

(** One joint, on abstract component functions (gx, gy, gz) with derivatives (ux, uy, uz). *)
Lemma joint_derive (c : V3) (P : M3) (qi di : R) (gx gy gz : R -> R) (ux uy uz t : R) :
  is_derive gx t ux -> is_derive gy t uy -> is_derive gz t uz ->
  let p := fun t => vadd c (mv P (rotz (qi + t * di) (mkV3 (gx t) (gy t) (gz t)))) in
  let v := mv P (rotz (qi + t * di) (vadd (vscale di (perp (mkV3 (gx t) (gy t) (gz t)))) (mkV3 ux uy uz))) in
  is_derive (fun t => vx (p t)) t (vx v) /\ is_derive (fun t => vy (p t)) t (vy v) /\
  is_derive (fun t => vz (p t)) t (vz v).
Proof.
  intros Hx Hy Hz p v. unfold p, v, vadd, mv, rotz, vscale, perp; simpl.
  assert (Ex : Derive (fun x => gx x) t = ux) by (apply is_derive_unique; exact Hx).
  assert (Ey : Derive (fun x => gy x) t = uy) by (apply is_derive_unique; exact Hy).
  assert (Ez : Derive (fun x => gz x) t = uz) by (apply is_derive_unique; exact Hz).
  assert (Dx : ex_derive (fun x => gx x) t) by (eexists; exact Hx).
  assert (Dy : ex_derive (fun x => gy x) t) by (eexists; exact Hy).
  assert (Dz : ex_derive (fun x => gz x) t) by (eexists; exact Hz).
  split; [|split]; (auto_derive; [repeat split; auto|rewrite ?Ex, ?Ey, ?Ez; ring]).
Qed.

Lemma derive_const (c t : R) : is_derive (fun _ => c) t 0.
Proof. auto_derive; [exact I|ring]. Qed.

Theorem chain_derivative (L : list Link) (tf : V3) (js : list (R * R)) (t : R) :
  is_derive (fun t => vx (ppos L tf js t)) t (vx (pvel L tf js t)) /\
  is_derive (fun t => vy (ppos L tf js t)) t (vy (pvel L tf js t)) /\
  is_derive (fun t => vz (ppos L tf js t)) t (vz (pvel L tf js t)).
Proof.
  revert js t. induction L as [|l ls IH]; intros js t.
  - destruct js; simpl; (split; [|split]); apply derive_const.
  - destruct js as [|[qi di] js]; simpl.
    + (split; [|split]); apply derive_const.
    + destruct (IH js t) as (Hx & Hy & Hz).
      exact (joint_derive (ltr l) (lrot l) qi di (fun t => vx (ppos ls tf js t)) (fun t => vy (ppos ls tf js t))
               (fun t => vz (ppos ls tf js t)) _ _ _ t Hx Hy Hz).
Qed.

(** ** Bounds on the velocity *)

Lemma vsub_scale_add (s : R) (a a' b b' : V3) :
  vsub (vadd (vscale s a) b) (vadd (vscale s a') b') = vadd (vscale s (vsub a a')) (vsub b b').
Proof. destruct a, a', b, b'. unfold vsub, vadd, vscale; simpl. f_equal; ring. Qed.

Theorem chain_speed (L : list Link) (tf : V3) (js : list (R * R)) (t : R) :
  all_orthogonal L -> vnorm (pvel L tf js t) <= speed L tf js.
Proof.
  revert js. induction L as [|l ls IH]; intros js HL.
  - destruct js; simpl; rewrite vnorm_zero; lra.
  - inversion HL as [|? ? Hl Hls]; subst. destruct js as [|[qi di] js]; simpl.
    + rewrite vnorm_zero; lra.
    + rewrite mv_isometry, rotz_isometry by exact Hl.
      eapply Rle_trans; [apply vnorm_triangle|]. rewrite vnorm_scale.
      pose proof (perp_norm (ppos ls tf js t)). pose proof (chain_reach ls tf js t Hls).
      pose proof (IH js Hls). pose proof (Rabs_pos di).
      assert (Rabs di * vnorm (perp (ppos ls tf js t)) <= Rabs di * reach ls tf)
        by (apply Rmult_le_compat_l; lra).
      lra.
Qed.

(** sum_{i,k} |Delta_i| |Delta_k| w_max(i,k), unrolled over the chain. *)
Fixpoint curv (L : list Link) (tf : V3) (js : list (R * R)) : R :=
  match L, js with
  | l :: ls, (_, di) :: js' => curv ls tf js' + 2 * Rabs di * speed ls tf js' + di * di * reach ls tf
  | _, _ => 0
  end.

Theorem chain_velocity_lipschitz (L : list Link) (tf : V3) (js : list (R * R)) (s t : R) :
  all_orthogonal L ->
  vnorm (vsub (pvel L tf js s) (pvel L tf js t)) <= curv L tf js * Rabs (s - t).
Proof.
  revert js. induction L as [|l ls IH]; intros js HL.
  - destruct js; simpl; unfold vsub, vzero; simpl; rewrite !Rminus_eq_0; fold vzero; rewrite vnorm_zero; lra.
  - inversion HL as [|? ? Hl Hls]; subst. destruct js as [|[qi di] js]; simpl.
    + unfold vsub, vzero; simpl. rewrite !Rminus_eq_0. fold vzero. rewrite vnorm_zero. lra.
    + rewrite mv_sub, mv_isometry by exact Hl.
      set (Ws := vadd (vscale di (perp (ppos ls tf js s))) (pvel ls tf js s)).
      set (Wt := vadd (vscale di (perp (ppos ls tf js t))) (pvel ls tf js t)).
      rewrite (vsub_split _ _ (rotz (qi + s * di) Wt)).
      eapply Rle_trans; [apply vnorm_triangle|].
      rewrite rotz_sub, rotz_isometry.
      pose proof (rotz_lipschitz (qi + s * di) (qi + t * di) Wt) as Hr.
      replace (qi + s * di - (qi + t * di)) with (di * (s - t)) in Hr by ring.
      rewrite Rabs_mult in Hr.
      (* |Ws - Wt| <= |di| D_rest |s - t| + C_rest |s - t| *)
      assert (HW : vnorm (vsub Ws Wt) <= Rabs di * (speed ls tf js * Rabs (s - t)) + curv ls tf js * Rabs (s - t)).
      { unfold Ws, Wt. rewrite vsub_scale_add. eapply Rle_trans; [apply vnorm_triangle|].
        rewrite vnorm_scale, perp_sub.
        pose proof (perp_norm (vsub (ppos ls tf js s) (ppos ls tf js t))).
        pose proof (chain_lipschitz ls tf js s t Hls). pose proof (IH js Hls). pose proof (Rabs_pos di).
        assert (Rabs di * vnorm (perp (vsub (ppos ls tf js s) (ppos ls tf js t)))
                <= Rabs di * (speed ls tf js * Rabs (s - t))) by (apply Rmult_le_compat_l; lra).
        lra. }
      (* |Wt| <= |di| reach_rest + D_rest *)
      assert (HWt : vnorm Wt <= Rabs di * reach ls tf + speed ls tf js).
      { unfold Wt. eapply Rle_trans; [apply vnorm_triangle|]. rewrite vnorm_scale.
        pose proof (perp_norm (ppos ls tf js t)). pose proof (chain_reach ls tf js t Hls).
        pose proof (chain_speed ls tf js t Hls). pose proof (Rabs_pos di).
        assert (Rabs di * vnorm (perp (ppos ls tf js t)) <= Rabs di * reach ls tf)
          by (apply Rmult_le_compat_l; lra).
        lra. }
      pose proof (Rabs_pos di). pose proof (Rabs_pos (s - t)).
      assert (Rabs di * Rabs (s - t) * vnorm Wt <= Rabs di * Rabs (s - t) * (Rabs di * reach ls tf + speed ls tf js))
        by (apply Rmult_le_compat_l; [nra|exact HWt]).
      assert (Hdd : Rabs di * Rabs di = di * di)
        by (pose proof (Rsqr_abs di) as Q; unfold Rsqr in Q; lra).
      assert (E : (curv ls tf js + 2 * Rabs di * speed ls tf js + di * di * reach ls tf) * Rabs (s - t)
                  = Rabs di * (speed ls tf js * Rabs (s - t)) + curv ls tf js * Rabs (s - t)
                    + Rabs di * Rabs (s - t) * (Rabs di * reach ls tf + speed ls tf js))
        by (rewrite <- Hdd; ring).
      rewrite E. lra.
Qed.

(** ** C <= K |Delta|^2 with K = sum_i w_i *)

Fixpoint wsum (L : list Link) (tf : V3) (js : list (R * R)) : R :=
  match L, js with l :: ls, _ :: js' => reach ls tf + wsum ls tf js' | _, _ => 0 end.

Fixpoint wsq (L : list Link) (tf : V3) (js : list (R * R)) : R :=
  match L, js with l :: ls, (_, di) :: js' => reach ls tf * (di * di) + wsq ls tf js' | _, _ => 0 end.

(** |Delta|^2 *)
Fixpoint sqn (js : list (R * R)) : R :=
  match js with [] => 0 | (_, di) :: js' => di * di + sqn js' end.

(** K: the sum of the weights of the chain. *)
Definition K_of (L : list Link) (tf : V3) : R := fold_right Rplus 0 (weights L tf).

Lemma sqn_nonneg js : 0 <= sqn js.
Proof. induction js as [|[? d] js IH]; simpl; nra. Qed.

Lemma wsum_nonneg L tf js : 0 <= wsum L tf js.
Proof.
  revert js. induction L as [|l ls IH]; intros [|j js]; simpl; try lra.
  pose proof (reach_nonneg ls tf). specialize (IH js). lra.
Qed.

Lemma wsq_nonneg L tf js : 0 <= wsq L tf js.
Proof.
  revert js. induction L as [|l ls IH]; intros [|[q d] js]; simpl; try lra.
  pose proof (reach_nonneg ls tf). specialize (IH js). nra.
Qed.

Lemma wsum_le_K L tf js : wsum L tf js <= K_of L tf.
Proof.
  unfold K_of. revert js. induction L as [|l ls IH]; intros [|j js]; simpl; try lra.
  - pose proof (reach_nonneg ls tf).
    assert (0 <= fold_right Rplus 0 (weights ls tf)).
    { clear IH. induction ls; simpl; [lra|]. pose proof (reach_nonneg ls tf). lra. }
    lra.
  - specialize (IH js). lra.
Qed.

(** 2 a X <= S a^2 + T when X^2 <= S T (S, T >= 0). *)
Lemma amgm (a X S T : R) : 0 <= S -> 0 <= T -> X * X <= S * T -> 2 * a * X <= S * (a * a) + T.
Proof.
  intros HS HT H. destruct (Req_dec S 0) as [E|E].
  - subst. assert (X = 0) by nra. subst. lra.
  - apply Rmult_le_reg_l with S; [lra|].
    pose proof (Rle_0_sqr (S * a - X)). unfold Rsqr in *. nra.
Qed.

(** Cauchy-Schwarz: (sum w_i |d_i|)^2 <= (sum w_i) (sum w_i d_i^2). *)
Lemma speed_cs L tf js : speed L tf js * speed L tf js <= wsum L tf js * wsq L tf js.
Proof.
  revert js. induction L as [|l ls IH]; intros [|[q d] js]; simpl; try lra.
  specialize (IH js). pose proof (reach_nonneg ls tf) as Hw.
  pose proof (wsum_nonneg ls tf js). pose proof (wsq_nonneg ls tf js).
  pose proof (speed_nonneg ls tf js).
  pose proof (amgm (Rabs d) (speed ls tf js) (wsum ls tf js) (wsq ls tf js) ltac:(assumption) ltac:(assumption) IH) as A.
  assert (Hdd : Rabs d * Rabs d = d * d) by (pose proof (Rsqr_abs d) as Q; unfold Rsqr in Q; lra).
  rewrite Hdd in A.
  assert (reach ls tf * (2 * Rabs d * speed ls tf js) <= reach ls tf * (wsum ls tf js * (d * d) + wsq ls tf js))
    by (apply Rmult_le_compat_l; lra).
  replace ((reach ls tf * Rabs d + speed ls tf js) * (reach ls tf * Rabs d + speed ls tf js))
    with (reach ls tf * reach ls tf * (Rabs d * Rabs d) + reach ls tf * (2 * Rabs d * speed ls tf js)
          + speed ls tf js * speed ls tf js) by ring.
  rewrite Hdd. nra.
Qed.

(** Every weight of the chain is at most its reach: sum w_i d_i^2 <= reach * |d|^2. *)
Lemma wsq_le L tf js : wsq L tf js <= reach L tf * sqn js.
Proof.
  revert js. induction L as [|l ls IH]; intros [|[q d] js]; simpl.
  - lra.
  - pose proof (vnorm_nonneg tf). pose proof (sqn_nonneg js). nra.
  - nra.
  - specialize (IH js). pose proof (vnorm_nonneg (ltr l)). pose proof (reach_nonneg ls tf).
    pose proof (sqn_nonneg js). nra.
Qed.

Theorem curvature_bound (L : list Link) (tf : V3) (js : list (R * R)) :
  curv L tf js <= K_of L tf * sqn js.
Proof.
  eapply Rle_trans; [|apply Rmult_le_compat_r; [apply sqn_nonneg|apply (wsum_le_K L tf js)]].
  revert js. induction L as [|l ls IH]; intros [|[q d] js]; simpl; try lra.
  specialize (IH js).
    pose proof (reach_nonneg ls tf) as Hw. pose proof (wsum_nonneg ls tf js).
    pose proof (sqn_nonneg js). pose proof (wsq_nonneg ls tf js).
    (* speed^2 <= wsum * wsq <= wsum * (reach * |d|^2) *)
    assert (Hs : speed ls tf js * speed ls tf js <= wsum ls tf js * (reach ls tf * sqn js)).
    { eapply Rle_trans; [apply speed_cs|]. apply Rmult_le_compat_l; [lra|apply wsq_le]. }
    pose proof (amgm (Rabs d) (speed ls tf js) (wsum ls tf js) (reach ls tf * sqn js)
                  ltac:(assumption) ltac:(nra) Hs) as A.
    assert (Hdd : Rabs d * Rabs d = d * d) by (pose proof (Rsqr_abs d) as Q; unfold Rsqr in Q; lra).
    rewrite Hdd in A. nra.
Qed.

(** ** The linearisation error of one tick, from the geometry *)

Lemma dot_sub (n a b : V3) : dot n a - dot n b = dot n (vsub a b).
Proof. destruct n, a, b. unfold dot, vsub; simpl. ring. Qed.

Lemma face_derive (nx ny nz b : R) (gx gy gz : R -> R) (ux uy uz t : R) :
  is_derive gx t ux -> is_derive gy t uy -> is_derive gz t uz ->
  is_derive (fun t => b - (nx * gx t + ny * gy t + nz * gz t)) t (- (nx * ux + ny * uy + nz * uz)).
Proof.
  intros Hx Hy Hz.
  assert (Ex : Derive (fun x => gx x) t = ux) by (apply is_derive_unique; exact Hx).
  assert (Ey : Derive (fun x => gy x) t = uy) by (apply is_derive_unique; exact Hy).
  assert (Ez : Derive (fun x => gz x) t = uz) by (apply is_derive_unique; exact Hz).
  assert (Dx : ex_derive (fun x => gx x) t) by (eexists; exact Hx).
  assert (Dy : ex_derive (fun x => gy x) t) by (eexists; exact Hy).
  assert (Dz : ex_derive (fun x => gz x) t) by (eexists; exact Hz).
  auto_derive; [repeat split; auto|]. rewrite Ex, Ey, Ez. ring.
Qed.

(** One tick: the face f (unit normal), the point's chain at q (the first components of js),
    the step Delta (their second components): phi t = d(q + t Delta), phi' 0 = - n.(J Delta). *)
Theorem geometric_linearisation (L : list Link) (tf : V3) (js : list (R * R)) (f : Face) :
  all_orthogonal L -> nsq (normal f) = 1 ->
  Rabs (dist f (ppos L tf js 1) - dist f (ppos L tf js 0) - - dot (normal f) (pvel L tf js 0))
    <= K_of L tf * sqn js / 2.
Proof.
  intros HL Hn.
  set (phi := fun t => dist f (ppos L tf js t)).
  set (phi' := fun t => - dot (normal f) (pvel L tf js t)).
  set (h := sqrt (sqn js)).
  assert (Hh : h ^ 2 = sqn js) by (unfold h; simpl; rewrite Rmult_1_r; apply sqrt_sqrt, sqn_nonneg).
  assert (Hnorm : vnorm (normal f) = 1) by (unfold vnorm; fold (nsq (normal f)); rewrite Hn; apply sqrt_1).
  assert (Hd : forall t, 0 <= t <= 1 -> derivable_pt_lim phi t (phi' t)).
  { intros t _. apply is_derive_Reals. destruct (chain_derivative L tf js t) as (Hx & Hy & Hz).
    unfold phi, phi', dist, dot. destruct f as [[nx ny nz] b]; simpl.
    exact (face_derive nx ny nz b _ _ _ _ _ _ t Hx Hy Hz). }
  assert (HK : forall t, 0 <= t <= 1 -> Rabs (phi' t - phi' 0) <= K_of L tf * t * h ^ 2).
  { intros t Ht. unfold phi'. cbv beta.
    assert (E : - dot (normal f) (pvel L tf js t) - - dot (normal f) (pvel L tf js 0)
                = - dot (normal f) (vsub (pvel L tf js t) (pvel L tf js 0))) by (rewrite <- dot_sub; ring).
    rewrite E, Rabs_Ropp.
    eapply Rle_trans; [apply cauchy_schwarz|]. rewrite Hnorm, Rmult_1_l.
    eapply Rle_trans; [apply chain_velocity_lipschitz; exact HL|].
    rewrite Rminus_0_r, (Rabs_right t) by lra.
    pose proof (curvature_bound L tf js). rewrite Hh.
    assert (0 <= curv L tf js).
    { pose proof (chain_velocity_lipschitz L tf js 1 0 HL). pose proof (vnorm_nonneg (vsub (pvel L tf js 1) (pvel L tf js 0))).
      rewrite Rminus_0_r, Rabs_R1 in H0. lra. }
    replace (K_of L tf * t * sqn js) with (t * (K_of L tf * sqn js)) by ring.
    rewrite Rmult_comm. apply Rmult_le_compat_l; lra. }
  pose proof (linearisation_error_half phi phi' (K_of L tf) h Hd HK) as H.
  rewrite Hh in H. exact H.
Qed.

(** Along a trajectory: tick k's chain state js k with |Delta_k|^2 <= H^2; D k, Dpred k, a_true k
    are d(q_k), d(q_k + Delta_k) and n.(J Delta_k): E_lin = K H^2 / 2. *)
Corollary geometric_linearisation_budget (L : list Link) (tf : V3) (f : Face) (js : nat -> list (R * R)) (H : R)
    (D Dpred a_true : nat -> R) :
  all_orthogonal L -> nsq (normal f) = 1 ->
  (forall k, sqn (js k) <= H ^ 2) ->
  (forall k, D k = dist f (ppos L tf (js k) 0) /\ Dpred k = dist f (ppos L tf (js k) 1) /\
             a_true k = dot (normal f) (pvel L tf (js k) 0)) ->
  forall k, Rabs (Dpred k - (D k - a_true k)) <= K_of L tf * H ^ 2 / 2.
Proof.
  intros HL Hn HH Hk k. destruct (Hk k) as (E0 & E1 & E2).
  replace (Dpred k - (D k - a_true k))
    with (dist f (ppos L tf (js k) 1) - dist f (ppos L tf (js k) 0) - - dot (normal f) (pvel L tf (js k) 0))
    by (rewrite E0, E1, E2; ring).
  eapply Rle_trans; [apply geometric_linearisation; assumption|].
  assert (0 <= K_of L tf) by (unfold K_of; clear; induction L; simpl; [lra|]; pose proof (reach_nonneg L tf); lra).
  pose proof (HH k). unfold Rdiv. apply Rmult_le_compat_r; [lra|]. apply Rmult_le_compat_l; assumption.
Qed.

(** ** The ball in closed loop with E_lin from the geometry

    Budget.v's [ball_closed_loop] with its [linearisation] hypothesis discharged: tick k's state is
    the chain at q_k with step Delta_k (js k, |Delta_k| <= H); D k, Dpred k and a_true k are the
    centre's distance to the face at q_k, at q_k + Delta_k, and n.(J Delta_k).  Left named: the
    gradient, tracking and percept errors, and the row every tick. *)
Corollary ball_closed_loop_geometric (L : list Link) (tf : V3) (f : Face) (js : nat -> list (R * R))
    (H gamma margin r : R) (dhat a : nat -> R) (E_grad E_track Z : R) :
  all_orthogonal L -> nsq (normal f) = 1 -> 0 < gamma <= 1 ->
  (forall k, sqn (js k) <= H ^ 2) ->
  let D := fun k => dist f (ppos L tf (js k) 0) in
  let Dpred := fun k => dist f (ppos L tf (js k) 1) in
  let a_true := fun k => dot (normal f) (pvel L tf (js k) 0) in
  (forall k, Rabs (a_true k - a k) <= E_grad) ->
  (forall k, Rabs (D (S k) - Dpred k) <= E_track) ->
  (forall k, Rabs (dhat k - D k) <= Z) ->
  (forall k, a k <= gamma * (dhat k - (margin + r))) ->
  K_of L tf * H ^ 2 / 2 + E_grad + E_track + gamma * Z <= gamma * margin ->
  r <= D O -> forall k, r <= D k.
Proof.
  intros HL Hn Hg HH D Dpred a_true Hgr Htr Hpe Hrow Hb H0 k.
  assert (Hlin : forall k, Rabs (Dpred k - (D k - a_true k)) <= K_of L tf * H ^ 2 / 2).
  { apply (geometric_linearisation_budget L tf f js H D Dpred a_true HL Hn HH).
    intros j. unfold D, Dpred, a_true. repeat split. }
  destruct (ball_closed_loop gamma margin r D Dpred dhat a a_true (K_of L tf * H ^ 2 / 2) E_grad E_track Z
              Hg Hlin Hgr Htr Hpe Hrow Hb H0 k) as [H1 H2].
  lra.
Qed.
